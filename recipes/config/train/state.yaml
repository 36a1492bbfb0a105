# obs=state's schedule is bc_rcp.yaml's train.*; a task changes it in train/state/<env>.yaml
defaults:
  - _self_
  - optional state@_here_: ${env}  # train/state/<env>.yaml: a task's own state schedule, if it has one
