"""Regenerate the Python dialect module from ``messages/tandem.xml`` with pymavlink's mavgen.

Usage: ``python -m messages.generate`` (writes ``messages/generated/tandem.py``).

mavgen resolves ``<include>common.xml</include>`` next to the dialect file, so the
dialect is generated in a temporary directory holding it and pymavlink's own
``common.xml`` (and its includes). The output is committed; ``tests/test_messages_dialect.py``
checks that regeneration reproduces it byte for byte.
"""

from __future__ import annotations

import contextlib
import io
import shutil
import tempfile
from pathlib import Path

import pymavlink
from pymavlink.generator import mavgen, mavparse

PACKAGE_DIR = Path(__file__).resolve().parent
DIALECT_XML = PACKAGE_DIR / "tandem.xml"
GENERATED = PACKAGE_DIR / "generated" / "tandem.py"
PYMAVLINK_DEFINITIONS = Path(pymavlink.__file__).resolve().parent / "dialects" / "v20"
INCLUDED_XML = ("common.xml", "standard.xml", "minimal.xml")


def generate_source(xml_path: Path = DIALECT_XML) -> str:
    """The generated Python 3 / MAVLink 2 module for ``xml_path``, as text."""
    with tempfile.TemporaryDirectory() as tmp:
        tmp_dir = Path(tmp)
        for name in INCLUDED_XML:
            shutil.copyfile(PYMAVLINK_DEFINITIONS / name, tmp_dir / name)
        shutil.copyfile(xml_path, tmp_dir / "tandem.xml")
        out = tmp_dir / "tandem.py"
        opts = mavgen.Opts(
            str(out), wire_protocol=mavparse.PROTOCOL_2_0, language="Python3", validate=True
        )
        log = io.StringIO()
        with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
            ok = mavgen.mavgen(opts, [str(tmp_dir / "tandem.xml")])
        if ok is False or not out.is_file():
            raise RuntimeError(f"mavgen failed for {xml_path}:\n{log.getvalue()}")
        return out.read_text()


def main() -> None:
    """Write ``messages/generated/tandem.py``."""
    GENERATED.write_text(generate_source())
    print(f"wrote {GENERATED}")


if __name__ == "__main__":
    main()
