"""ASEQ-MARL: the framework core.

Configs (:mod:`aseq_marl.model.config`), payoffs (eq5–eq14, :mod:`aseq_marl.model.payoffs`),
the game and its equilibria (eq15–eq17, :mod:`aseq_marl.method.game`), theory of mind
(eq18, :mod:`aseq_marl.method.tom`), the ASEQ reward (eq19, :mod:`aseq_marl.method.reward`),
training (:mod:`aseq_marl.training`), metrics, experiments, rerun recording and
the ``aseq`` CLI. The world lives in the ``envs`` package, the agents in ``agents``.
"""

__version__ = "0.1.0"
