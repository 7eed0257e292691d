"""Machine side: output dialects, machine profiles, transports, simulated devices.

Imports nothing from `pipeline/` except the toolpath types.
"""
