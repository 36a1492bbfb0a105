name: rgb_agentview
object_state: false   # one camera + proprioception, no object poses
cameras: [agentview]
image_size: 84
crop: 76              # random 76x76 crops in training, the centre crop at evaluation (and in ONNX)
trunk: conv           # a CPU-sized CNN (GroupNorm); resnet18: the paper's trunk, ~10x the compute
keypoints: 32          # one token per camera of 32 spatial-softmax keypoints (robomimic's), not the 5x5 map's 25 tokens; null: the map (docs/results/studies/images.md "Run 3: keypoint tokens")
fast_render: true     # no reflections: about 2x cheaper env steps on a CPU (benchmarks/render_cost.py); demos and evaluation alike
