"""``neuflow weights list | fetch NAME | path NAME``: the named weights of :mod:`neuflow.hub.registry`."""

from __future__ import annotations

import argparse
import contextlib
import signal
from typing import Iterator

from ..hub.registry import FETCH_DEADLINE, FETCH_SOURCES, MAX_DOWNLOAD_BYTES


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "weights", help="list, download or locate the named weights (things, sintel, synthetic, v2_things...)",
        description="Named weights: the official NeuFlow v1 files (things, sintel) and NeuFlow v2 files (v2_things, "
                    "v2_sintel, v2_mixed), downloaded only by 'fetch', and the bundled default (synthetic). Any "
                    "--weights option takes these names. "
                    "Cache: $NEUFLOW_HOME/weights (default ~/.cache/neuflow/weights); a mirror: "
                    "NEUFLOW_WEIGHTS_URL=URL replaces the base URL of every file (URL/<file name>).")
    actions = parser.add_subparsers(dest="action", metavar="ACTION")
    actions.required = True
    listing = actions.add_parser("list", help="the registry: names, files, training data, paper metrics, status")
    listing.set_defaults(func=_list)
    fetch = actions.add_parser("fetch", help="download weights into the cache (checked, atomic)",
                               description="Download into the cache with a progress bar. The file is checked (at "
                                           f"most {MAX_DOWNLOAD_BYTES >> 20} MiB within {FETCH_DEADLINE / 60:g} "
                                           "minutes, byte count, SHA-256 or git blob SHA-1 where known, the loader's "
                                           "checks, a strict load into the network) before it appears; a failed or "
                                           "interrupted "
                                           "download leaves nothing behind. A cached file is checked, not "
                                           "downloaded again (unless --force).")
    fetch.add_argument("names", nargs="+", metavar="NAME", help="registry names (see neuflow weights list)")
    fetch.add_argument("--force", action="store_true", help="download again even if cached")
    fetch.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    fetch.add_argument("--source", choices=FETCH_SOURCES, default="github",
                       help="github (default): the file's source repository, or NEUFLOW_WEIGHTS_URL; hub: the "
                            "Hugging Face Hub's copy (v2_mixed; a safetensors file, needs the safetensors package; "
                            "HF_ENDPOINT honoured)")
    fetch.set_defaults(func=_fetch)
    path = actions.add_parser("path", help="print the file of NAME (an error if it is not fetched yet)")
    path.add_argument("name", metavar="NAME")
    path.set_defaults(func=_path)


def _list(args: argparse.Namespace) -> int:
    from ..core.errors import DownloadError
    from ..core.fileio import sweep_leftovers
    from ..hub.digests import recorded_digest
    from ..hub.registry import WEIGHTS, is_available, neuflow_home, weights_dir, weights_path

    sweep_leftovers(weights_dir())  # temporary files of a killed fetch

    for info in WEIGHTS.values():
        where = weights_path(info.name)
        status = ("bundled" if info.bundled else "cached") if is_available(info.name) else "not downloaded"
        print(f"{info.name}: {info.description}")
        print(f"  file      {info.file_name} ({status}: {where})")
        print(f"  model     {info.builder} ({info.num_params:,} parameters)")
        if info.url:
            print(f"  source    {info.url}")
        if info.hub_url:
            print(f"  hub       {info.hub_url} (--source hub)")
        print(f"  trained   {info.training_data}")
        print(f"  licence   {info.license}")
        metrics = ", ".join(f"{k} {v:g}" for k, v in info.metrics.items())
        print(f"  metrics   {metrics} ({info.metrics_source})")
        print(f"  refine    {info.refine} (what --refine auto runs after the network with these weights)")
        if info.iterations:
            print(f"  iters     {', '.join(f'{k}={v}' for k, v in info.iterations.items())} (the call defaults)")
        if info.git_blob_sha1:
            print(f"  git sha1  {info.git_blob_sha1} (the source repository's blob digest: a fetch must match it)")
        registered = info.sha256 or ("none (bundled)" if info.bundled else "unknown (a fetch verifies by a strict "
                                                                          "state-dict load)")
        on_disk = f"; file on disk: {_sha256(where)}" if where.is_file() else ""
        print(f"  sha256    registered: {registered}{on_disk}")
        for file_name in filter(None, (None if info.bundled else info.file_name, info.hub_file_name)):
            record = neuflow_home() / "digests" / f"{file_name}.sha256"
            try:
                digest = recorded_digest(record)
            except DownloadError as exc:
                digest = f"unreadable ({exc})"
            if digest is not None:  # trust on first use: what every later fetch of this file must match
                print(f"  recorded  {file_name}: {digest} (at its first fetch: {record})")
    return 0


def _sha256(path) -> str:
    import hashlib

    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


@contextlib.contextmanager
def _sigterm_interrupts() -> Iterator[None]:
    """SIGTERM (``kill``, a job scheduler) stops a download as Ctrl-C does: its temporary file is removed."""
    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    try:
        previous = signal.signal(signal.SIGTERM, interrupt)
    except ValueError:  # not the main thread: signals cannot be handled here
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _fetch(args: argparse.Namespace) -> int:
    from ..core.errors import InputError
    from ..hub.registry import WEIGHTS, fetch_command, fetch_weights, weights_dir, weights_info

    infos = {weights_info(name).name: weights_info(name) for name in args.names}  # all checked before any download
    hub = args.source == "hub"
    lacking = [info.name for info in infos.values() if hub and not info.bundled and info.hub_repo is None]
    if lacking:
        raise InputError(f"--source hub: {', '.join(lacking)} have no Hugging Face Hub source (entries with one: "
                         f"{', '.join(i.name for i in WEIGHTS.values() if i.hub_repo) or 'none'}); fetch them "
                         "without --source hub")
    for info in infos.values():
        cached = not (info.bundled or args.force) and (weights_dir() / (info.hub_file_name if hub else
                                                                        info.file_name)).is_file()
        with _sigterm_interrupts():
            path = fetch_weights(info.name, force=args.force, progress=not args.no_progress, source=args.source)
        again = f"`{fetch_command(info.name)}{' --source hub' if hub else ''} --force`"
        note = ("bundled" if info.bundled else
                f"already cached and checked; {again} downloads it again" if cached else
                f"downloaded from {info.hub_url if hub else info.url}")
        print(f"{info.name}: {path} ({note})")
    return 0


def _path(args: argparse.Namespace) -> int:
    from ..hub.registry import weights_file

    print(weights_file(args.name))
    return 0
