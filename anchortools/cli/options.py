"""Options shared by several subcommands: ``--set NAME=VALUE`` start values, ``--dask ADDRESS`` and
``--no-progress``/``--quiet``, ``--allow-legacy``."""

from __future__ import annotations

import contextlib

import numpy as np


def start_values(items) -> dict:
    """Parse repeated ``--set NAME=VALUE`` options.

    Parameters
    ----------
    items : sequence of str
        ``"NAME=VALUE"`` strings, VALUE a finite number.

    Returns
    -------
    dict
        Name -> value (float).

    Raises
    ------
    ValueError
        One line naming the malformed item.
    """
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise ValueError(f"--set expects NAME=VALUE, got {item!r}")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise ValueError(f"--set {name.strip()}: {value!r} is not a number") from None
        if not np.isfinite(out[name.strip()]):
            raise ValueError(f"--set {name.strip()}: {value!r} is not finite")
    return out


def add_dask_argument(parser) -> None:
    """Add ``--dask ADDRESS`` (read with :func:`dask_executor`) to a subcommand's parser.

    Parameters
    ----------
    parser : argparse.ArgumentParser
    """
    parser.add_argument("--dask", default=None, metavar="ADDRESS",
                        help="run the tasks on the dask.distributed scheduler at ADDRESS (e.g. tcp://host:8786) "
                             "instead of local processes; needs the optional dask[distributed] dependency")


@contextlib.contextmanager
def dask_executor(address: str | None):
    """The executor of a ``dask.distributed`` client connected to ``address``, closed on exit.

    Parameters
    ----------
    address : str or None
        Scheduler address (e.g. ``tcp://host:8786``); None yields None (run locally).

    Yields
    ------
    concurrent.futures.Executor or None

    Raises
    ------
    ImportError
        ``dask.distributed`` is not installed (it is an optional dependency).
    RuntimeError
        No scheduler answers at ``address`` within 30 s.
    """
    if address is None:
        yield None
        return
    try:
        # an optional and heavy dependency: imported only when --dask is given
        from distributed import Client
    except ImportError:
        raise ImportError("--dask needs dask.distributed: pip install 'dask[distributed]'") from None
    try:
        client = Client(address, timeout=30)
    except (OSError, TimeoutError) as exc:
        raise RuntimeError(f"cannot connect to the dask scheduler at {address}: {exc}") from None
    try:
        yield client.get_executor()
    finally:
        client.close()


def add_progress_argument(parser, what: str = "progress output") -> None:
    """Add ``--no-progress`` (alias ``--quiet``; ``args.no_progress``) to a subcommand's parser.

    Parameters
    ----------
    parser : argparse.ArgumentParser
    what : str
        What the option turns off, for the help text.
    """
    parser.add_argument("--no-progress", "--quiet", dest="no_progress", action="store_true",
                        help=f"no {what} (--quiet is the same)")


def add_allow_legacy_argument(parser) -> None:
    """Add ``--allow-legacy``: also read saved models of format version 2 (no digest).

    Parameters
    ----------
    parser : argparse.ArgumentParser
    """
    parser.add_argument("--allow-legacy", action="store_true",
                        help="also load model files of format version 2, which carry no digest (a change to them "
                             "goes undetected); save them again to upgrade")
