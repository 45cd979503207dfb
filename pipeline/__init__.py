"""The pipeline: the job spec, the stage table with each stage's adapter, and the runner that wires them."""
