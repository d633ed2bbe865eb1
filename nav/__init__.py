"""nav: mapless navigation with parallel distributional deep RL on TorchRL + MuJoCo."""
