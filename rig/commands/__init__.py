"""The ``rig`` commands, one module per group, each with ``register(app)``."""
