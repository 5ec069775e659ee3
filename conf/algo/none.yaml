# No training (the Human row, or an untrained policy's closed loop).
stages: {}
