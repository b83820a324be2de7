"""The fleet key: where a node finds it, how a run makes one (pure: no rclpy).

One secret per fleet signs what the robots' nodes exchange: ring tokens (slip_consensus.token_codec),
the global model on ``slip_model`` and the estimates on ``local_information``
(slip_common.message_auth). A node reads it from the file its ``key_file`` parameter names or, with
no file, from the environment variable ``SLIP_FLEET_KEY``; the key itself is never a parameter, so
it shows in no parameter dump, command line or log.

A fleet started on one host makes a key for the run (``make_key``) and hands it to its nodes in
their environment. A fleet split over hosts needs the same key on every host: ``make_key_file``
writes one, readable by its owner only, to copy to the others.
"""
from __future__ import annotations

import os
import secrets
from pathlib import Path
from typing import Optional

KEY_ENV = "SLIP_FLEET_KEY"
KEY_BYTES = 32           # 256 bits, hex-encoded: the HMAC-SHA256 key length
HOW_TO_MAKE = ("make one with `python -m slip_common.fleet_key FILE` (or any secret of your own), copy it to "
               "every host and pass --set key_file=FILE")


def make_key() -> str:
    """A fresh random key, hex text (printable, so it can travel in an environment variable)."""
    return secrets.token_hex(KEY_BYTES)


def make_key_file(path: str | Path) -> Path:
    """Write a fresh key to ``path``, mode 0600, refusing to overwrite an existing file."""
    path = Path(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(make_key() + "\n")
    return path


def load_key(key_file: str = "", environ: Optional[dict[str, str]] = None) -> Optional[bytes]:
    """The fleet key from ``key_file`` (whitespace stripped) or the environment; None when neither
    is set. Raises ValueError (with the file's name, never its content) for an empty key file and
    OSError when it cannot be read."""
    if key_file:
        key = Path(key_file).read_bytes().strip()
        if not key:
            raise ValueError(f"key file {key_file} is empty")
        return key
    env = (os.environ if environ is None else environ).get(KEY_ENV, "").strip()
    return env.encode() if env else None


def main(argv: Optional[list[str]] = None) -> int:
    import argparse
    import sys

    ap = argparse.ArgumentParser(prog="python -m slip_common.fleet_key",
                                 description="Write a new random fleet key (mode 0600) for a fleet split over "
                                             "hosts: copy it to each host and run fleet.py --set key_file=FILE.")
    ap.add_argument("file", help="where to write the key (must not exist)")
    args = ap.parse_args(argv)
    try:
        path = make_key_file(args.file)
    except OSError as exc:
        print(f"error: {args.file}: {exc.strerror}", file=sys.stderr)
        return 2
    print(f"wrote a new fleet key to {path} (readable by you only)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
