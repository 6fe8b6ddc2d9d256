"""``python -m sitl_mock`` runs the ``sitl-mock`` CLI."""

from sitl_mock.cli import main

raise SystemExit(main())
