"""vivla: ViVLA ("See Once, Then Act") and the pipeline that builds it."""

__version__ = "0.1.0"
