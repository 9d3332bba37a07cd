"""plant: the MuJoCo plant of pegvs — physics, controllers, FMU export, bags and experiments."""
