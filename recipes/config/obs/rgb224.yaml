name: rgb224
object_state: false
cameras: [agentview]
image_size: 224       # the paper's resolution
