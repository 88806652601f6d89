"""TOML reading on every supported Python: the standard library's ``tomllib`` (3.11+), else ``tomli``."""
try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: pyproject.toml installs tomli there
    import tomli as tomllib

TOMLDecodeError = tomllib.TOMLDecodeError
load = tomllib.load
loads = tomllib.loads

__all__ = ["TOMLDecodeError", "load", "loads"]
