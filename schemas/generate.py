"""Regenerate the protobuf modules beside the `.proto` sources.

Run as ``python -m dynswitch.schemas.generate`` after editing a `.proto` file. The sources are
compiled under the virtual path ``dynswitch/v1/`` so the descriptors stored in every recording
carry unique, meaningful file names, then the generated imports are made package-relative.
Needs the ``grpcio-tools`` package (the ``test`` extra).
"""

from __future__ import annotations

import re
import shutil
import sys
import tempfile
from pathlib import Path

SCHEMA_DIR = Path(__file__).resolve().parent
VIRTUAL_DIR = Path("dynswitch") / "v1"
_IMPORT = re.compile(r"^from dynswitch\.v1 import (\w+_pb2) as (\w+)$", re.MULTILINE)


def proto_sources() -> list[Path]:
    """The `.proto` files of the schema package, sorted by name."""
    return sorted(SCHEMA_DIR.glob("*.proto"))


def generate(out_dir: Path) -> list[Path]:
    """Compile every `.proto` source into ``out_dir``; returns the written module paths."""
    from grpc_tools import protoc  # imported here: a build-time tool, not a runtime need

    out_dir = Path(out_dir)
    written: list[Path] = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        src = root / "src" / VIRTUAL_DIR
        src.mkdir(parents=True)
        gen = root / "gen"
        gen.mkdir()
        names = []
        for proto in proto_sources():
            shutil.copyfile(proto, src / proto.name)
            names.append(str(VIRTUAL_DIR / proto.name))
        include = str(Path(protoc.__file__).parent / "_proto")
        args = ["protoc", f"-I{root / 'src'}", f"-I{include}", f"--python_out={gen}", *names]
        if protoc.main(args) != 0:
            raise RuntimeError("protoc failed on the dynswitch schemas")
        for module in sorted((gen / VIRTUAL_DIR).glob("*_pb2.py")):
            text = _IMPORT.sub(r"from . import \1 as \2", module.read_text())
            target = out_dir / module.name
            target.write_text(text)
            written.append(target)
    return written


def main() -> int:
    for path in generate(SCHEMA_DIR):
        sys.stdout.write(f"wrote {path.name}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
