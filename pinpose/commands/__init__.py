"""Sub-commands of the ``pinpose`` CLI, one module per area."""
