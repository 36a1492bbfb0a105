name: state
object_state: true
cameras: []
image_size: 84
