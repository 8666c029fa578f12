"""seod's shipped data, installed with the package: `seod.share.config` (the repository's `config/`:
default and in-process configs, platform profiles, sensor sheets, scenarios, the DBC, Zenoh configs) and
`seod.share.models` (the repository's `models/`: ONNX detectors and policy with their cards, the
expiration tables, and the training code that made them). Find them through `seod.resources`."""
