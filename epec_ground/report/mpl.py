"""The one matplotlib setup of every picture the tool draws: the ``Agg`` backend (files
only, no display, the same pixels on every machine), chosen before ``pyplot`` is imported.

matplotlib is heavy: it is imported at the first picture, not with this module.
"""

from __future__ import annotations


def agg_pyplot():
    """``matplotlib.pyplot`` on the ``Agg`` backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
