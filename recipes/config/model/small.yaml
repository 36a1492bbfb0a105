preset: small            # paper Table A.1
overrides: {}         # any RCPConfig field, e.g. +model.overrides.dropout=0.0
