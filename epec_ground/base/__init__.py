"""The base layer: what every other part of EPEC Ground may use, and which uses nothing of
it (``tests/test_layers.py`` keeps that true).

:mod:`~epec_ground.base.errors`  the one-line error family (``EpecError``: the file and the
    reason) and the display of paths and URIs (passwords redacted)
:mod:`~epec_ground.base.fileio`  atomic, bounded reads and writes of the files the tool owns
:mod:`~epec_ground.base.yamlio`  the one YAML reader (safe, bounded, duplicate keys refused)
:mod:`~epec_ground.base.plain`  numpy values to plain Python numbers at every boundary that
    serializes them
:mod:`~epec_ground.base.transforms`  rigid transforms, rotations, skew and SO(3) Jacobians
:mod:`~epec_ground.base.units`  numbers as people read them (mm, px, degrees)
:mod:`~epec_ground.base.identity`  people's names as the two-person rule compares them

The configuration, :mod:`epec_ground.config`, belongs to this layer too (it imports only
these modules) but keeps the name SPEC §2 gives it.
"""
