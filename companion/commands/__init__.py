"""One module per ``guardian`` sub-command; see ``companion.commands.cli``."""
