# metrics.csv is always written; csv adds torchrl's CSVLogger (one file per scalar under logs/).
backend: csv
