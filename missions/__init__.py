"""Mission files shipped with Guardian (installed as ``companion.missions``)."""
