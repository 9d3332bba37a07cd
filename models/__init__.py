"""models: the model zoo of pegvs — regressor architectures, training, registry and export."""
