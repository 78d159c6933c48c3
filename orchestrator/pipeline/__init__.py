"""What is built once per scenario before the loops: plant, PWA model, scheduling problem, plans, controllers.

:class:`Pipeline` builds each part on first use; the modules beside it hold the parts
(identification, planning, the plant check, plant setup and step-test experiments).
"""

from .chain import Pipeline

__all__ = ["Pipeline"]
