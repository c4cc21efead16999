"""``neuflow weights list | fetch NAME | path NAME``: the named weights of :mod:`neuflow.pretrained`."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "weights", help="list, download or locate the named weights (things, sintel, synthetic)",
        description="Named weights: the official NeuFlow v1 files (things, sintel), downloaded only by "
                    "'fetch', and the bundled default (synthetic). Any --weights option takes these names. "
                    "Cache: $NEUFLOW_HOME/weights (default ~/.cache/neuflow/weights); a mirror: "
                    "NEUFLOW_WEIGHTS_URL=URL replaces the base URL of every file (URL/<file name>).")
    actions = parser.add_subparsers(dest="action", metavar="ACTION")
    actions.required = True
    listing = actions.add_parser("list", help="the registry: names, files, training data, paper metrics, status")
    listing.set_defaults(func=_list)
    fetch = actions.add_parser("fetch", help="download weights into the cache (checked, atomic)",
                               description="Download into the cache with a progress bar. The file is checked (byte "
                                           "count, SHA-256 where known, a strict load into NeuFlow v1) before it "
                                           "appears; a failed download leaves nothing behind.")
    fetch.add_argument("names", nargs="+", metavar="NAME", help="registry names (see neuflow weights list)")
    fetch.add_argument("--force", action="store_true", help="download again even if cached")
    fetch.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    fetch.set_defaults(func=_fetch)
    path = actions.add_parser("path", help="print the file of NAME (an error if it is not fetched yet)")
    path.add_argument("name", metavar="NAME")
    path.set_defaults(func=_path)


def _list(args: argparse.Namespace) -> int:
    from ..pretrained import WEIGHTS, is_available, weights_path

    for info in WEIGHTS.values():
        where = weights_path(info.name)
        status = ("bundled" if info.bundled else "cached") if is_available(info.name) else "not downloaded"
        print(f"{info.name}: {info.description}")
        print(f"  file      {info.file_name} ({status}: {where})")
        if info.url:
            print(f"  source    {info.url}")
        print(f"  trained   {info.training_data}")
        print(f"  licence   {info.license}")
        metrics = ", ".join(f"{k} {v:g}" for k, v in info.metrics.items())
        print(f"  metrics   {metrics} ({info.metrics_source})")
        registered = info.sha256 or ("none (bundled)" if info.bundled else "unknown (a fetch verifies by a strict "
                                                                          "state-dict load)")
        on_disk = f"; file on disk: {_sha256(where)}" if where.is_file() else ""
        print(f"  sha256    registered: {registered}{on_disk}")
    return 0


def _sha256(path) -> str:
    import hashlib

    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _fetch(args: argparse.Namespace) -> int:
    from ..pretrained import fetch_weights, is_available, weights_info

    infos = {weights_info(name).name: weights_info(name) for name in args.names}  # all checked before any download
    for info in infos.values():
        cached = is_available(info.name) and not args.force
        path = fetch_weights(info.name, force=args.force, progress=not args.no_progress)
        note = "bundled" if info.bundled else "already cached" if cached else f"downloaded from {info.url}"
        print(f"{info.name}: {path} ({note})")
    return 0


def _path(args: argparse.Namespace) -> int:
    from ..pretrained import resolve_weights, weights_info

    print(resolve_weights(weights_info(args.name).name))
    return 0
