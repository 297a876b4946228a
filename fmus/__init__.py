"""Sources of the amd-cosim FMUs (one folder per model, ``common/`` shared).

These files are not imported from here: ``amd-cosim build`` copies each
model's script, the shared FMI support and the physics core into the FMU.
"""
