"""The controller on hardware: the exported C text, its compile-replay-time proof and its ONNX
graphs, the wire protocol, the exported C server, the served process and the plant's side of
the wire (``exo hil``).
"""

__all__ = ["c_export", "export_check", "hil", "onnx_export", "serve", "server_c", "wire"]
