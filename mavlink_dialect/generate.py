"""Generate the Python module of the aerial_manipulation MAVLink dialect, and its standalone XML.

One implementation for the hatch build hook (``hatch_build.py`` loads this file by path, before the
project is installed), the tests and developers::

    python -m mavlink_dialect.generate                 # regenerate mavlink_dialect/aerial_manipulation.py
    python -m mavlink_dialect.generate --out-dir DIR   # ... into DIR
    python -m mavlink_dialect.generate --standalone    # also rewrite aerial_manipulation_standalone.xml
    python -m mavlink_dialect.generate --check         # exit 1 if either file is stale

Keep this file free of project imports: only the standard library and pymavlink.

How it works: ``aerial_manipulation.xml`` says ``<include>common.xml</include>``, and mavgen resolves an include
relative to the directory of the including file. The generator therefore copies our XML and, from the
installed pymavlink (``pymavlink/dialects/v20``), every file of its include closure (common.xml, standard.xml,
minimal.xml) into a temporary directory, runs ``mavgen.mavgen`` there (MAVLink 2, Python3, schema validation
on), and moves the result into place. common.xml is therefore the one of the pymavlink that builds, and is
never committed. mavgen names the module's ``DIALECT`` after the output file's stem and records only the XML
base names, so the output is byte-for-byte reproducible for a given pymavlink version.

The standalone XML (for MAVSDK's MavlinkDirect, whose libmav parser resolves ``<include>`` against a file path
and has none when given an XML string) is the same file with its ``<include>`` removed. The MAV_CMD extension
stays: libmav flattens every enum entry into one name -> value map and never checks that an enum it extends
exists, so MAVSDK users can look the command up by name; enum references of fields (``enum="MAV_FRAME"``) are
not resolved by libmav either. Only the messages' field lists matter on the wire (CRC_EXTRA), and they are
byte-identical to the main XML's.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import re
import shutil
import sys
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

HERE = Path(__file__).resolve().parent
DIALECT_NAME = "aerial_manipulation"
DIALECT_XML = HERE / f"{DIALECT_NAME}.xml"
STANDALONE_XML = HERE / f"{DIALECT_NAME}_standalone.xml"
MODULE_FILENAME = f"{DIALECT_NAME}.py"

_INCLUDE_LINE = re.compile(r"^[ \t]*<include>[^<]*</include>[ \t]*\r?\n", re.MULTILINE)
_XML_DECLARATION = re.compile(r"\A<\?xml[^>]*\?>\r?\n")
_STANDALONE_NOTE = (
    "<!--\n"
    "  GENERATED from aerial_manipulation.xml by write_standalone() in mavlink_dialect/generate.py; do not edit.\n"
    "  Self-contained copy for MAVSDK MavlinkDirect.load_custom_xml(): the same enums and messages, without the\n"
    "  include of common.xml (MAV_FRAME and MAV_CMD, referenced or extended here, are the common.xml enums).\n"
    "-->\n"
)


class DialectGenerationError(RuntimeError):
    """mavgen rejected the dialect (the message carries mavgen's output)."""


def pymavlink_definitions_dir() -> Path:
    """The MAVLink 2 XML definitions shipped inside the installed pymavlink wheel."""
    import pymavlink

    return Path(pymavlink.__file__).resolve().parent / "dialects" / "v20"


def _includes(xml_file: Path) -> list[str]:
    root = ET.parse(xml_file).getroot()
    return [(inc.text or "").strip() for inc in root.findall("include")]


def include_closure(xml_file: Path, definitions_dir: Path) -> list[str]:
    """Relative names of every file ``xml_file`` includes, directly or not, looked up in ``definitions_dir``."""
    seen: list[str] = []
    pending = _includes(xml_file)
    while pending:
        name = pending.pop(0)
        if name in seen:
            continue
        path = definitions_dir / name
        if not path.is_file():
            raise DialectGenerationError(f"{xml_file.name} includes {name}, which is not in {definitions_dir}")
        seen.append(name)
        pending.extend(_includes(path))
    return seen


def _write_if_changed(target: Path, data: bytes) -> None:
    """Replace ``target`` atomically, and leave it (and its mtime) alone if it already holds ``data``."""
    if target.is_file() and target.read_bytes() == data:
        return
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def generate_bytes(xml_file: Path = DIALECT_XML) -> bytes:
    """Run mavgen on ``xml_file`` (MAVLink 2, Python3, validated) and return the module's source."""
    from pymavlink.generator import mavgen, mavparse

    xml_file = Path(xml_file)
    definitions = pymavlink_definitions_dir()
    with tempfile.TemporaryDirectory(prefix="mavgen-") as tmp_name:
        tmp = Path(tmp_name)
        shutil.copyfile(xml_file, tmp / xml_file.name)
        for name in include_closure(xml_file, definitions):
            (tmp / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(definitions / name, tmp / name)
        output = tmp / "out" / MODULE_FILENAME  # the file stem becomes the module's DIALECT
        output.parent.mkdir()
        opts = mavgen.Opts(str(output), wire_protocol=mavparse.PROTOCOL_2_0, language="Python3", validate=True)
        log = io.StringIO()
        try:
            with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
                ok = mavgen.mavgen(opts, [str(tmp / xml_file.name)])
        except SystemExit as exc:  # mavgen exits on validation errors
            detail = f"{exc.code}\n" if isinstance(exc.code, str) else ""
            raise DialectGenerationError(f"mavgen failed on {xml_file.name}:\n{log.getvalue()}{detail}") from None
        if not ok or not output.is_file():
            raise DialectGenerationError(f"mavgen failed on {xml_file.name}:\n{log.getvalue()}")
        return output.read_bytes()


def generate(out_dir: Path, xml_file: Path = DIALECT_XML) -> Path:
    """Generate ``aerial_manipulation.py`` into ``out_dir`` (created if needed) and return its path."""
    target = Path(out_dir) / MODULE_FILENAME
    _write_if_changed(target, generate_bytes(xml_file))
    return target


def standalone_xml_text(xml_file: Path = DIALECT_XML) -> str:
    """The dialect without its ``<include>``s, for parsers that do not follow includes (MAVSDK MavlinkDirect)."""
    text = Path(xml_file).read_text(encoding="utf-8")
    text, count = _INCLUDE_LINE.subn("", text)
    if count == 0 or "<include" in text:
        raise DialectGenerationError(f"{Path(xml_file).name}: expected <include> lines of their own")
    declaration = _XML_DECLARATION.match(text)
    head = declaration.group(0) if declaration else ""
    text = head + _STANDALONE_NOTE + text[len(head):]
    ET.fromstring(text.encode("utf-8"))  # still well-formed
    return text


def write_standalone(path: Path = STANDALONE_XML, xml_file: Path = DIALECT_XML) -> Path:
    """Write the standalone XML (committed next to the dialect XML) and return its path."""
    _write_if_changed(Path(path), standalone_xml_text(xml_file).encode("utf-8"))
    return Path(path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m mavlink_dialect.generate",
        description="Generate the pymavlink module of the aerial_manipulation dialect.",
    )
    parser.add_argument("--out-dir", type=Path, default=HERE, help="where to write aerial_manipulation.py")
    parser.add_argument("--standalone", action="store_true", help=f"also rewrite {STANDALONE_XML.name}")
    parser.add_argument("--check", action="store_true", help="write nothing; exit 1 if a file is stale")
    args = parser.parse_args(argv)
    try:
        if args.check:
            stale = []
            module = args.out_dir / MODULE_FILENAME
            if not module.is_file() or module.read_bytes() != generate_bytes():
                stale.append(module)
            if not STANDALONE_XML.is_file() or STANDALONE_XML.read_text(encoding="utf-8") != standalone_xml_text():
                stale.append(STANDALONE_XML)
            for path in stale:
                print(f"stale: {path}", file=sys.stderr)
            return 1 if stale else 0
        print(generate(args.out_dir))
        if args.standalone:
            print(write_standalone())
    except DialectGenerationError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
