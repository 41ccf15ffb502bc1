"""The one use of importlib.metadata's private functions, isolated here.

Why: a plug-in class's code identity (:func:`cpsmc.common.codehash.class_code`)
needs the distributions that provide one top-level name. The public answer,
``importlib.metadata.packages_distributions()``, infers the top-level names of
every distribution on the path from its list of files (a path object for each
file of numpy, of scipy...) to build a mapping of which one name is read.
:func:`distributions_of` asks the two questions ``packages_distributions``
asks of each distribution, through its own two functions
(``_top_level_declared``, ``_top_level_inferred``: no public function answers
for one distribution), and infers only where the answer can be yes. Where
those functions are missing (another Python), ``packages_distributions``
itself answers. ``tests/test_store.py`` compares the two answers;
``benchmarks/bench_plugin.py`` measures them.
"""

from __future__ import annotations

import importlib.metadata as metadata


def distributions_of(top: str) -> list[str]:
    """The names of the installed distributions that provide the top-level
    module or package ``top`` (an identifier), in the order Python finds
    them, a distribution once for each time it names ``top``: what
    ``packages_distributions().get(top, [])`` gives.

    Each distribution's declared names (``top_level.txt``) are read as
    ``packages_distributions`` reads them. Its names are inferred from its
    list of files only where that list can hold ``top``: an inferred name is
    part of a path the RECORD lists (CSV quotes change no identifier), so a
    RECORD whose text does not contain ``top`` cannot give it. A distribution
    without a RECORD (egg-info, an empty one) is inferred from its other
    lists, as there."""
    declared = getattr(metadata, "_top_level_declared", None)
    inferred = getattr(metadata, "_top_level_inferred", None)
    if declared is None or inferred is None:
        return metadata.packages_distributions().get(top, [])
    names = []
    for dist in metadata.distributions():
        tops = declared(dist)
        if not tops:
            record = dist.read_text("RECORD")
            tops = inferred(dist) if not record or top in record else ()
        times = sum(1 for name in tops if name == top)
        if times:
            names.extend([dist.metadata["Name"]] * times)
    return names
