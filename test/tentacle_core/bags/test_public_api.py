"""The bags stand on public APIs only: no private rosbags module, no subclass of a storage writer."""

from __future__ import annotations

import ast
from pathlib import Path

import tentacle_core.bags as bagio

SRC = Path(__file__).resolve().parents[3] / "src"
#: what rosbags documents as its API (the package roots); its storage plugins, typesys.base/store and
#: rosbag2.metadata are internals that change between releases
ROSBAGS_PUBLIC = {"rosbags.rosbag2", "rosbags.typesys", "rosbags.highlevel", "rosbags.interfaces"}
MCAP_PUBLIC = {"mcap.writer", "mcap.reader", "mcap.stream_reader", "mcap.records", "mcap.exceptions"}


def _imported_modules(path: Path) -> set[str]:
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            found.add(node.module)
    return found


def test_no_private_module_of_rosbags_or_mcap_is_imported_anywhere_in_src():
    wrong = []
    for path in sorted(SRC.rglob("*.py")):
        for module in _imported_modules(path):
            if module.startswith("rosbags") and module not in ROSBAGS_PUBLIC:
                wrong.append(f"{path.relative_to(SRC)} imports {module}")
            if module.split(".")[0] == "mcap" and module not in MCAP_PUBLIC:
                wrong.append(f"{path.relative_to(SRC)} imports {module}")
    assert not wrong, "\n".join(wrong)


def test_no_class_of_the_bags_package_subclasses_a_foreign_writer_or_reader():
    package = Path(bagio.__file__).parent
    for path in package.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef):
                bases = {ast.unparse(b) for b in node.bases}
                assert not bases & {"McapWriter", "Writer", "Reader", "Sqlite3Writer"}, f"{path.name}: {node.name}"


def test_the_package_re_exports_its_public_names():
    for name in bagio.__all__:
        assert hasattr(bagio, name), name
    assert {"BagWriter", "read_messages", "repair", "FrameKeeper", "BagError"} <= set(bagio.__all__)
