"""Training scripts for the project's own ONNX models (make models). Needs the `train` extra (torch)."""
