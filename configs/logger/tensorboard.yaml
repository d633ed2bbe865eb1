# torchrl TensorboardLogger (needs `pip install tensorboard`) under logs/.
backend: tensorboard
