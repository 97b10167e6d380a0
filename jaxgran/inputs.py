"""Checks of the files a command is given, before anything is built or compiled.

Every foreseeable fault of an input (a config, a LAMMPS data file, a checkpoint, a run or scan
folder) raises `InputError` (or `config.ConfigError`) with a one-line message that names the
file and what is wrong; the command line prints it and exits with status 2
(`jaxgran/cli.py`). The checks here are the ones that need more than one file or more than
parsing: overlapping atoms, a checkpoint that belongs to another config or packing, a scan
folder with a member missing, and the data-file velocities jaxgran will not use.
"""

from __future__ import annotations


class InputError(ValueError):
    """An input file that cannot be used; the message names the file and the fault."""
