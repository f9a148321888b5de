"""The C sources that ship with the package (``cadelac/codegen/c/``), and their rendering.

A source is either plain C (``lstm_kernel.c``: its sizes come in as ``#define`` lines put
before it) or a template ``*.in.c`` with named ``${placeholder}`` fields filled by
:func:`render` (``string.Template``, the way l4casadi and acados_template render theirs from
files). A field left unfilled, or a value for no field, is an error rather than a silently
wrong kernel.
"""

from __future__ import annotations

import string
from collections.abc import Mapping
from pathlib import Path

from cadelac.errors import ConfigError

#: The folder of the C sources (package data, see ``pyproject.toml``).
SOURCE_DIR = Path(__file__).with_name("c")


def source_path(name: str) -> Path:
    """Path of the shipped C source ``name`` (e.g. ``"lstm_kernel.c"``)."""
    return SOURCE_DIR / name


def render(name: str, values: Mapping[str, object]) -> str:
    """The template ``name`` with every ``${field}`` replaced by ``str(values[field])``.

    Raises:
        ConfigError: when a field has no value, a value has no field, or the template has
            a ``$`` that is not a field.
    """
    template = string.Template(source_path(name).read_text())
    if not template.is_valid():  # a stray "$" in the C text
        raise ConfigError(f"template {name} has a '$' that is not a ${{field}}")
    fields = set(template.get_identifiers())
    if fields != set(values):
        raise ConfigError(
            f"template {name}: fields without values {sorted(fields - set(values))}, "
            f"values without fields {sorted(set(values) - fields)}"
        )
    return template.substitute({k: str(v) for k, v in values.items()})
