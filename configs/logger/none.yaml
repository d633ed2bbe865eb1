# Only metrics.csv.
backend: none
