#!/usr/bin/env python3
"""Vendor a pinned three.js into ``femtools/reporting/viewer/vendor/`` (the reports' 3-D viewer).

Fetches ``three-<VERSION>.tgz`` from the npm registry, checks the tarball's sha512 against the
registry's ``dist.integrity`` (and against the integrity pinned here, so a re-published tarball
is noticed), then checks each copied file's sha256 against :data:`FILES` before writing it::

    python scripts/vendor_three.py            # fetch, check, copy
    python scripts/vendor_three.py --check    # only check the vendored files against the pins (offline)
    python scripts/vendor_three.py --tarball three-0.147.0.tgz   # from a tarball at hand (npm pack three@0.147.0)

Why three r147: the reports must work from ``file://`` with no network, and Chromium refuses
``<script type="module" src=...>`` and ``fetch()`` from a ``file://`` page (null origin). So the
viewer loads classic scripts only. r147 is the last release shipping both ``build/three.min.js``
(a UMD file defining ``window.THREE``; from r150 it logs a deprecation warning, r160 drops it)
and the classic ``examples/js/controls/OrbitControls.js`` (removed in r148), so nothing needs
re-bundling: the files are copied byte for byte and their checksums are the upstream ones.
OrbitControls (rather than a hand-written orbit) because it is the maintained control with
damping, pan, zoom to cursor and touch that every three.js user knows.
"""

from __future__ import annotations

import argparse
import base64
import hashlib
import io
import json
import sys
import tarfile
import urllib.request
from pathlib import Path

VERSION = "0.147.0"
#: sha512 of the registry tarball (the registry's ``dist.integrity``), pinned.
INTEGRITY = "sha512-LPTOslYQXFkmvceQjFTNnVVli2LaVF6C99Pv34fJypp8NbQLbTlu3KinZ0zURghS5zEehK+VQyvWuPZ/Sm8fzw=="
REGISTRY = "https://registry.npmjs.org/three"
#: tarball member -> (vendored file name, sha256 of its bytes).
FILES = {
    "package/build/three.min.js": ("three.min.js", "f34446bf875b5fb0dcd93819ffe1d9e182d46634ee855f5d904c6c4ac7cdbc95"),
    "package/examples/js/controls/OrbitControls.js": (
        "OrbitControls.js", "b4c6e53f98538535b11fd6655627d47fb5877b3ad972568bff0a7026c4b6d5c4"),
    "package/LICENSE": ("LICENSE", "fbf3943930dacbf56aabb8dc5d816440bd16aa6f4cc78ddbdf12106ee1807832"),
}
VENDOR = Path(__file__).resolve().parents[1] / "femtools" / "reporting" / "viewer" / "vendor"


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def integrity(data: bytes) -> str:
    """The npm ``dist.integrity`` string (Subresource Integrity, sha512) of ``data``."""
    return "sha512-" + base64.b64encode(hashlib.sha512(data).digest()).decode("ascii")


def _get(url: str) -> bytes:
    with urllib.request.urlopen(url, timeout=60) as r:
        return r.read()


def fetch_tarball() -> bytes:
    """The registry's tarball of three ``VERSION``, checked against the registry's integrity."""
    meta = json.loads(_get(f"{REGISTRY}/{VERSION}"))
    dist = meta["dist"]
    if dist["integrity"] != INTEGRITY:
        raise SystemExit(f"vendor_three: the registry's integrity for three {VERSION} is {dist['integrity']}, "
                         f"not the pinned {INTEGRITY}")
    data = _get(dist["tarball"])
    if integrity(data) != dist["integrity"]:
        raise SystemExit(f"vendor_three: {dist['tarball']}: sha512 does not match the registry's dist.integrity")
    return data


def extract(tarball: bytes) -> dict[str, bytes]:
    """Vendored file name -> bytes from the tarball, each checked against its pinned sha256."""
    if integrity(tarball) != INTEGRITY:
        raise SystemExit(f"vendor_three: the tarball is not three {VERSION} (sha512 differs from the pin)")
    out = {}
    with tarfile.open(fileobj=io.BytesIO(tarball), mode="r:gz") as tar:
        for member, (name, digest) in FILES.items():
            f = tar.extractfile(member)
            if f is None:
                raise SystemExit(f"vendor_three: {member} missing from the tarball")
            data = f.read()
            if sha256(data) != digest:
                raise SystemExit(f"vendor_three: {member}: sha256 {sha256(data)} is not the pinned {digest}")
            out[name] = data
    return out


def check(vendor: Path = VENDOR) -> list[str]:
    """Problems with the vendored files (missing or checksum differing from the pins); empty when fine."""
    problems = []
    for name, digest in FILES.values():
        p = vendor / name
        if not p.is_file():
            problems.append(f"{p}: missing")
        elif sha256(p.read_bytes()) != digest:
            problems.append(f"{p}: sha256 differs from the pin in scripts/vendor_three.py")
    return problems


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="only check the vendored files against the pins")
    ap.add_argument("--tarball", type=Path, help="use this three-<VERSION>.tgz instead of fetching it")
    args = ap.parse_args(argv)
    if args.check:
        problems = check()
        for line in problems:
            print(f"vendor_three: {line}", file=sys.stderr)
        print("vendor_three: ok" if not problems else "vendor_three: run scripts/vendor_three.py to re-vendor")
        return 1 if problems else 0
    tarball = args.tarball.read_bytes() if args.tarball else fetch_tarball()
    files = extract(tarball)
    VENDOR.mkdir(parents=True, exist_ok=True)
    for name, data in files.items():
        tmp = VENDOR / f".{name}.tmp"
        tmp.write_bytes(data)
        tmp.replace(VENDOR / name)
        print(f"vendor_three: {VENDOR / name} ({len(data)} bytes, three {VERSION})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
