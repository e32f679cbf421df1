"""The model: configs, the vectorised equation kernels and the payoffs (paper eq5-eq14, §III).

The bottom layer of the stack (docs/architecture.md): it imports nothing else of the project.
"""
