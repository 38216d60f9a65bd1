"""tapeid: identification, tuning and sim-to-real diagnosis for two-reel tape transports.

Built on one CasADi model of the direct-drive transport of Mathur & Messner (IEEE TCST 1998).
Layers, bottom to top: ``errors``, ``data`` and ``model``; ``ident`` and ``tune``; ``diagnose``
and ``report``; ``cli``.
"""

__version__ = "0.1.0"
