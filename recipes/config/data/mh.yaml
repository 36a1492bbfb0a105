# @package data
# data=mh: demos of six operators of mixed skill (rcp_modules/data/operators.py), as robomimic's MH
# sets: 300 demos, 50 per operator; each demo's profile in its attributes, mask/<skill> and
# mask/operator_<name> filter keys in the file
operators: mixed
n_demos: 300
