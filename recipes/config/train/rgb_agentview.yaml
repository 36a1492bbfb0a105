# obs=rgb_agentview: one camera, obs=rgb's schedule
defaults:
  - rgb
