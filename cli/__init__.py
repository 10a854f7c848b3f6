"""The `qrkit` command line (installed as the package `qrkit_cli`; the library never imports it)."""
