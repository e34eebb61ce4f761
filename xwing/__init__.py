"""The ``xwing`` command: one name for the four processes and the tools (``xwing.cli``). No process's code lives
here; see docs/architecture.md."""
