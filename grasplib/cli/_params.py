"""``--params FILE.toml``: one way for every computing command to take :class:`~grasplib.params.Params`.

A params file is a flat TOML table of ``Params`` fields in SI units (metres, radians, newtons, kilograms)::

    # my-tuning.toml
    index_seed = 1
    top_poses = 8
    penetration = 0.008

Fields not in the file keep their defaults. Without ``--params``, commands that read an indexed library use
the parameters stored with its index (so an index tuned from Python is served, not refused as stale), and
the others use the defaults.
"""
from __future__ import annotations

from ..errors import GrasplibError
from ..params import DEFAULT, Params


def add_params_argument(parser, default: str = "those stored with the library's index, else the built-in "
                                               "defaults") -> None:
    """Add ``--params FILE.toml`` to an argparse (sub)parser; ``default`` says what runs without it."""
    parser.add_argument("--params", metavar="FILE.toml", default=None,
                        help=f"parameters (a flat TOML table of Params fields, SI units); default: {default}")


def read_params(path) -> Params:
    """A :class:`Params` from a TOML file; :class:`~grasplib.errors.GrasplibError` naming the file and field."""
    import dataclasses
    import difflib

    from .. import _toml as tomllib
    from ..errors import InputError
    from ..inputs import loads_toml, read_text

    try:
        doc = loads_toml(read_text(path, "parameters file"), path, "parameters file")  # bounded
    except InputError as e:
        raise GrasplibError(e.message.replace("not valid TOML", "not a valid TOML file:", 1), path=path) from None
    except OSError as e:
        raise GrasplibError(f"cannot read parameters: {e.strerror or e}", path=path) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise GrasplibError(f"not a valid TOML file: {e}", path=path) from None
    known = [f.name for f in dataclasses.fields(Params) if f.name != "extra"]
    for key, value in doc.items():
        if key not in known:
            close = difflib.get_close_matches(key, known, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise GrasplibError(f"unknown parameter {key!r}{hint}", path=path)
        if isinstance(value, dict):
            raise GrasplibError(f"parameter {key!r} must be a value, not a table", path=path)
    try:
        return Params.from_dict(doc)
    except (TypeError, ValueError) as e:
        raise GrasplibError(str(e), path=path) from None


def params_from_args(args, snapshot=None) -> Params:
    """The parameters a command runs with: ``--params FILE``, else the snapshot's index's, else the defaults.

    ``--seed`` (where a command has one) overrides the seed of whichever was chosen.
    """
    params: Params = DEFAULT
    if getattr(args, "params", None):
        params = read_params(args.params)
    elif snapshot is not None:
        from ..indexdata import stored_params

        params = stored_params(snapshot) or DEFAULT
    seed = getattr(args, "seed", None)
    return params if seed is None else params.replace(seed=seed)
