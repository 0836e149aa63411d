"""The operator's tools: preflight, log plots and the mission reference docs.

They sit above the flight service and below the CLI commands.
"""
