"""The project's own models as data: ONNX detectors and policy with their cards, and the safety tables
(`luts/`); installed as `seod.share.models`. The training scripts (`training/`, make models) stay out
of the wheel."""
