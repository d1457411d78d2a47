"""The torch-free runtime: plans from an exported planner (``bf export``) with ``onnxruntime``,
NumPy and :mod:`bfref` only (:mod:`bflightning.runtime.onnx_planner`).

Nothing here imports torch, so the base install (NumPy, SciPy) plus ``onnxruntime`` plans.
This package imports nothing at import time.
"""
