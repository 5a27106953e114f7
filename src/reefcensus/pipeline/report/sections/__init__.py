"""The report's sections, in the order of the page; each module defines one ``SECTION``
(:class:`reefcensus.pipeline.report.section.Section`).  Adding a section is its module and
one line here (see ``docs/architecture.md``)."""

from __future__ import annotations

from reefcensus.pipeline.report.section import Section
from reefcensus.pipeline.report.sections import (
    abundance,
    caveats,
    density,
    figures,
    files,
    habitat,
    maps,
    meaning,
    methods,
    sizes,
    species_habitat,
    stages,
    summary,
    validation,
)

SECTIONS: list[Section] = [
    summary.SECTION,
    abundance.SECTION,
    meaning.SECTION,
    density.SECTION,
    caveats.SECTION,
    maps.SECTION,
    habitat.SECTION,
    sizes.SECTION,
    species_habitat.SECTION,
    validation.SECTION,
    figures.SECTION,
    methods.SECTION,
    stages.SECTION,
    files.SECTION,
]

__all__ = ["SECTIONS", "Section"]
