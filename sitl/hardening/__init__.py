"""Hardening tools: link fuzzing and attack (:mod:`sitl.hardening.linkfuzz`,
:mod:`sitl.hardening.linkattack`) and fuzzing of missions and the operator socket
(:mod:`sitl.hardening.inputfuzz`)."""
