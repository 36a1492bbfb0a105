name: rgb
object_state: false   # robomimic's image setting: camera + proprioception, no object poses
cameras: [agentview]
image_size: 84
