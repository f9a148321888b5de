"""The shipped C sources: templates render only with every field filled, and every source is
package data (a wheel without them would build no kernel)."""

from __future__ import annotations

import fnmatch
import tomllib
from pathlib import Path

import pytest

import cadelac
from cadelac.codegen import templates
from cadelac.errors import ConfigError


def test_a_template_needs_exactly_its_fields(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "t.in.c").write_text("int ${name}(void) { return $value; }\n")
    monkeypatch.setattr(templates, "SOURCE_DIR", tmp_path)
    assert templates.render("t.in.c", {"name": "f", "value": 3}) == "int f(void) { return 3; }\n"
    with pytest.raises(ConfigError, match=r"fields without values \['value'\]"):
        templates.render("t.in.c", {"name": "f"})
    with pytest.raises(ConfigError, match=r"values without fields \['other'\]"):
        templates.render("t.in.c", {"name": "f", "value": 3, "other": 1})
    (tmp_path / "bad.in.c").write_text("int $1;\n")
    with pytest.raises(ConfigError, match="not a"):
        templates.render("bad.in.c", {})


def test_every_c_source_is_package_data() -> None:
    root = Path(cadelac.__file__).parent
    pyproject = tomllib.loads((root.parent / "pyproject.toml").read_text())
    patterns = pyproject["tool"]["setuptools"]["package-data"]["cadelac"]
    sources = [p.relative_to(root).as_posix() for p in templates.SOURCE_DIR.iterdir()]
    assert {"codegen/c/delan_kernel.in.c", "codegen/c/lstm_kernel.c"} <= set(sources)
    for s in sources:
        assert any(fnmatch.fnmatch(s, pat) for pat in patterns), f"{s} would not ship"
