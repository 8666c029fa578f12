"""Training scripts for the project's own ONNX models (make models). Needs the `train` extra (torch).

Not part of the wheel: only the models' data (.onnx, cards, tables) ships, as `seod.share.models`.
"""
