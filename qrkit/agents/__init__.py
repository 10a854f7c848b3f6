"""The QR-D3QN agent family (PyTorch): `networks`, `losses` (targets too), `replay`, `agent`, `config`.

Nothing is imported here, so `qrkit.agents.config` stays free of torch (the CLI reads it at start-up).
"""
