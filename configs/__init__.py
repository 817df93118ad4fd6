"""Packaged configuration (TOML); installed as ``rigjax.configs``. See rigjax/params.py."""
