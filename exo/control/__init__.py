"""One module per controller: each registers itself with :func:`exo.config.registry.register`.

:mod:`exo.config.registry` imports every module here once, so a controller added as a module of
this package (with its config section beside its class, and its test) is known to the
schema, the stages' keys, the CLI and ``exo bench`` without a list elsewhere naming it.
``paper`` declares the paper's controllers and the project's PI baselines (their classes
are :mod:`exo.hybrid`'); ``lqr`` is a baseline written wholly in its module.
"""
