"""``python -m hdagap_bringup``: the product's front door."""

from hdagap_bringup.cli import main

raise SystemExit(main())
