"""The method: the game and its equilibria (eq15-eq17), theory of mind (eq18) and the
ASEQ reward (eq19). Built on the model and the worlds (docs/architecture.md).
"""
