"""Undertone: a real-time physical model of a bowed string that plays ALF undertones.

The installed package gathers the repository's top-level folders under one name:
``undertone.engine`` (engine/), ``undertone.cli`` (cli/) and the built-in presets
and demos as package data (``undertone.presets``, from presets/).
"""


def __getattr__(name):
    # The version is read from the installed metadata only when asked for: importing
    # importlib.metadata costs ~27 ms of every start-up (a warm start is ~1 s here).
    if name == "__version__":
        from importlib import metadata

        try:
            return metadata.version("undertone-engine")
        except metadata.PackageNotFoundError:      # a checkout used without installing it
            return "0+unknown"
    raise AttributeError(f"module 'undertone' has no attribute {name!r}")
