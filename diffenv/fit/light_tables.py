"""What a fit of the environment builds the renders' light techniques from: a held snapshot.

The unbiased estimator samples the environment's bright set and subtracts a control variate
(:mod:`diffenv.sampling`), both built from the map when a render starts. When the map is the
fitted parameter it changes on every iteration, and building them anew each time cost about
a third of a glossy fit's iteration (*a bright-set table over every cell of the map*). Any
density whose samples and pdfs agree, and any control variate whose integral is its own,
leave the estimate and its gradient unbiased
(:func:`diffenv.render.sampled.light_tables_from`), so the fit renders with tables built
from a detached snapshot of the map, renewed every :data:`REFRESH` iterations and at every
level change. A stale table costs variance only: the sun it samples is where the map's sun
was up to ``REFRESH`` iterations ago.

The snapshot is part of a checkpoint (:meth:`LightTables.arrays`), so a resumed fit renders
with the tables the uninterrupted one would have used, and is the same fit.
"""

from __future__ import annotations

import copy

import drjit as dr
import mitsuba as mi
import numpy as np

__all__ = ["REFRESH", "LightTables"]

#: Iterations between two snapshots of the fitted environment.
REFRESH = 10


class LightTables:
    """The snapshot and when it was taken (``since``: the iteration, ``level``: the level)."""

    def __init__(self):
        self.snapshot = None
        self.since = None
        self.level = None

    def source(self, scene, fitted: bool, iteration: int, level: int):
        """The map the renders of ``iteration`` build their light techniques from: None when
        the environment is not fitted (its tables are cached as they are), else the
        snapshot, taken now from ``scene.environment`` if none is held, it is
        :data:`REFRESH` iterations old or the level changed."""
        if not fitted or scene.environment is None:
            return None
        if self.snapshot is None or level != self.level or iteration - self.since >= REFRESH:
            self.snapshot = _detached(scene.environment, dr.detach(scene.environment.data))
            self.since, self.level = iteration, level
        return self.snapshot

    def arrays(self) -> dict:
        """What a checkpoint stores (nothing without a snapshot)."""
        if self.snapshot is None:
            return {}
        return {"light_tables": np.asarray(self.snapshot.data.numpy(), np.float32),
                "light_tables_since": np.array(self.since),
                "light_tables_level": np.array(self.level)}

    def restore(self, stored: dict, environment) -> None:
        """Take the snapshot of a checkpoint's ``stored`` arrays back, in the type and frame
        of ``environment`` (the fit's map); none if the checkpoint holds none."""
        if "light_tables" not in stored or environment is None:
            return
        self.snapshot = _detached(environment, mi.TensorXf(stored["light_tables"]))
        self.since = int(stored["light_tables_since"])
        self.level = int(stored["light_tables_level"])


def _detached(environment, data: mi.TensorXf):
    """A shallow copy of ``environment`` holding ``data`` (evaluated now: later steps of the
    fit never change it)."""
    snapshot = copy.copy(environment)
    snapshot.data = mi.TensorXf(data)
    dr.eval(snapshot.data)
    return snapshot
