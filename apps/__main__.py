"""``python -m apps``: the ``ssda-viz`` command."""

from apps.cli import main

main()
