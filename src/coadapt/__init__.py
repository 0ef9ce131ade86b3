"""coadapt: models of how people adapt to a robot, fitted to logs, planned against.

Subpackages, in import order: ``logs`` → ``tasks`` → ``models`` → ``inference`` /
``planning`` → ``robots`` → ``cli``.
"""

__version__ = "0.1.0"
