"""Packaged presets: TOML files holding only overrides of the config defaults."""
