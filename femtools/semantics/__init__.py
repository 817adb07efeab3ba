"""Facial semantics of the model (paper II-C): upper-face region, 49 inner landmarks, 17 face
contours and segments, as one versioned JSON document per model (``docs/semantics.md``).

Modules: :mod:`.schema` (data model, validator), :mod:`.synthetic` (generated for the synthetic
template), :mod:`.transfer` (from a reference mesh through registration), :mod:`.io` (read,
write, import user-marked files), :mod:`.carry` (down the decimation pyramid), :mod:`.stage`
(``femtools semantics``). Only numpy is imported here.
"""

from .carry import carry_semantics
from .io import export_items, import_semantics, read_semantics, write_semantics
from .schema import (
                     CONTOUR_NAMES,
                     INNER49,
                     INNER49_GROUPS,
                     INNER49_NAMES,
                     SCHEMA,
                     VERSION,
                     Semantics,
                     SemanticsError,
                     from_document,
                     to_document,
)

__all__ = ["CONTOUR_NAMES", "INNER49", "INNER49_GROUPS", "INNER49_NAMES", "SCHEMA", "VERSION", "Semantics",
           "SemanticsError", "carry_semantics", "export_items", "from_document", "import_semantics",
           "read_semantics", "to_document", "write_semantics"]
