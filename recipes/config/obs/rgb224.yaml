name: rgb224
object_state: false
cameras: [agentview]
image_size: 224       # the paper's resolution
crop: 200             # random 200x200 crops in training, the centre crop at evaluation (and in ONNX)
trunk: resnet18       # camera trunk: resnet18 (the paper's) | conv (a CPU-sized CNN with GroupNorm)
keypoints: null       # K: one token per camera of K spatial-softmax keypoints (robomimic's), in place of the feature map's h*w tokens
fast_render: false    # robosuite's own rendering (with reflections), as robomimic's datasets
