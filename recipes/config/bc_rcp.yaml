# python recipes/bc_rcp.py env=Lift  (groups: env=Lift|Stack|PickPlaceCan|Square|TwoArmLift|TwoArmHandover, model=small|base|large,
#                                     data=scripted|mh (one scripted operator | six of mixed skill),
#                                     obs=state|rgb|rgb_agentview|rgb224, logger=csv|wandb,
#                                     train=state|rgb|rgb_agentview: picked by obs unless given,
#                                     train/rgb/<env>.yaml: a task's camera schedule,
#                                     train/state/<env>.yaml: a task's state schedule)
defaults:
  - env: Lift
  - model: small
  - obs: state
  - logger: csv
  - _self_
  - data: scripted  # data=mh: six operators of mixed skill, 300 demos (data/mh.yaml)
  - optional train: ${obs}  # train/<obs>.yaml: an observation set's own schedule, if it has one

seed: 42  # paper A.1
resume: null  # a checkpoint.pt of a stopped run: continue it to the same final step

data:
  path: null          # a robomimic HDF5 to train on instead of generating scripted demos
  n_demos: 100
  cache_dir: ${oc.env:RCP_DEMO_CACHE,${hydra:runtime.cwd}/outputs/demos}
  valid_fraction: 0.1
  workers: null       # processes for demo collection; null: 2 with cameras, 1 without
  seed: 0             # demo seeds start here; evaluation seeds never reach them

train:               # state's schedule; train/<obs>.yaml changes it for obs=<obs>, train/state/<env>.yaml for a task
  steps: 3000         # paper: 20,000 epochs on a GPU; this default fits the 20-minute CPU budget
  batch_size: 64      # paper: 64
  lr: 3.0e-4          # paper: 1e-4 (for 20,000 epochs); the short CPU schedule needs a larger step
  backbone_lr: 3.0e-5 # paper: 1e-5, a tenth of lr; only for pretrained camera trunks (backbone_weights)
  backbone_weights: null  # a torchvision resnet18 state_dict (.pt) for the camera trunks; null: random, trained at lr
  precision: fp32     # fp32 | bf16 (autocast of the forward pass)
  weight_decay: 0.05  # paper: 0.05
  betas: [0.9, 0.95]  # paper: AdamW (0.9, 0.95)
  warmup_steps: 150   # paper: 40 warm-up epochs; 5% of the schedule here
  grad_clip: 3.0      # paper: 3.0
  segment_ratio: 0.8  # paper: alpha = 0.8
  open_end_prob: 0.1
  level_weights: null # default 1/L per level
  segments_per_sample: 1
  ema_decay: null     # e.g. 0.999: act with (and save) a moving average of the weights
  ema_power: null     # with ema_decay: warm it up as Chi et al., min(ema_decay, 1 - n**-power) at update n
  val_every: 500
  val_batches: 8
  ckpt_every: 100    # a slow run (one thread beside others) loses at most this many steps when killed
  log_every: 50
  threads: null       # torch threads; null: OMP_NUM_THREADS if set, else the cores idle at the start (docs/scaling.md "Threads")

eval:
  episodes: 50
  seed_offset: null    # null: EVAL_SEED_OFFSET (1,000,000), above every demo seed
  execution: ensemble # ensemble (ACT temporal ensembling) | open_loop | receding
  decay: null         # temporal-ensembling decay m; null: 1.6 / H (0.1 at H=16); paper (and ACT): 0.01; chosen on tuning seeds (docs/results/studies/tuning.md "Execution and decay (Stack)", "Ensembling at longer chunks (Square, H=64)")
  replan_every: 8     # receding horizon: replan after this many executed steps
  workers: null       # evaluation processes; null: 2 with cameras, 1 without
  horizon: null       # steps before an evaluation episode is truncated; null: env.horizon
  video: false        # with a camera (obs=rgb): save the first video_episodes episodes as mp4
  video_episodes: 3
  backend: torch      # torch | onnx: export policy.onnx (full depth) and act with onnxruntime
  quantize: null      # null | int8 | int8_channel (backend onnx): also write policy_<quantize>.onnx and act with it
  compile: false      # backend torch: torch.compile (inductor) the policy first, in each evaluation process (docs/export.md "torch.compile")
  parent_latents: true  # false (RCP): every level reads the null latent, as segment mode trains; for train.segment_ratio=1.0
  reward_shaping: false  # true: robosuite's shaped reward; results.json gets each episode's maximum (its stage, for a failed one)

progress: true
