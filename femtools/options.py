"""The one convention of stage options: frozen, keyword-only dataclasses whose every field
carries its CLI help text (``cli/options.py`` generates one ``--option`` per field from it)."""

from __future__ import annotations

from dataclasses import field
from typing import Any


def opt(default: Any, help_text: str) -> Any:
    """A dataclass field with ``default`` and the CLI help ``help_text``."""
    return field(default=default, metadata={"help": help_text})
