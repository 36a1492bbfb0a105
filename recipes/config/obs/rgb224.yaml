name: rgb224
object_state: false
cameras: [agentview]
image_size: 224       # the paper's resolution
crop: 200             # random 200x200 crops in training, the centre crop at evaluation (and in ONNX)
trunk: resnet18       # camera trunk: resnet18 (the paper's) | conv (a CPU-sized CNN with GroupNorm)
fast_render: false    # robosuite's own rendering (with reflections), as robomimic's datasets
