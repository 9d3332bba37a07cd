"""What a cell does with the plant: collect self-supervised data (with centring by
probing), configure a component (Fig. 2) and run the Table I experiment."""
