"""One module per ``guardian`` sub-command; see ``companion.cli``."""
