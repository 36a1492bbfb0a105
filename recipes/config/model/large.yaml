preset: large            # paper Table A.1
horizon: null           # actions per chunk, any integer >= 2; null: the preset's k**depth
overrides: {}         # any RCPConfig field, e.g. +model.overrides.dropout=0.0
