"""balance-harness: evaluate balance controllers on a true robot under model, sensor and actuator errors.

Sub-packages: ``models`` and ``controllers`` (the folders of those names), then the harness's parts
(``trial``, ``logs``, ``pictures``, ``analysis``, ``batches``, ``measure``, ``cli``), mapped in
``docs/architecture.md``.
"""
