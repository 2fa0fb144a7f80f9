"""ml-collections configs: `get_config(arg)` files selected with `--config file.py:variant`."""
