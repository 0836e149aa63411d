"""``python -m companion`` is the same as the ``guardian`` command."""

from companion.commands.cli import main

raise SystemExit(main())
