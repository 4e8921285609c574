"""The staged pipeline: a config file read (``extends``, overrides, validation, cross-field
checks), the one cached-stage protocol, every stage declared with its upstream stages, the
stages' keys and the locators of their artifacts, the store as a whole (``exo store``) and
finding a trained model for a config.
"""

__all__ = ["consistency", "keys", "load", "model_search", "reach", "stage", "stage_graph", "store"]
