"""Control laws: observation + goal -> camera twist V_C (v, ω) in the camera frame."""
