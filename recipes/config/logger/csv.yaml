backend: csv          # TorchRL CSVLogger (logs/), plus one wide metrics.csv
project: rcp
mode: offline         # unused by csv
