# python recipes/bc_act.py env=Lift  (the ACT baseline: everything but the model as in bc_rcp.yaml)
defaults:
  - bc_rcp
  - override model: act
  - _self_
