"""``python -m rog_cell`` is the same as the ``rog-cell`` console script."""

from rog_cell.cli import main

raise SystemExit(main())
