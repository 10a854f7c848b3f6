"""qrkit data in other tools' formats: Minari (Farama's offline-RL datasets)."""
