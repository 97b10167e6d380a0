"""The error of an input file that cannot be used."""


class InputError(ValueError):
    """An input file that cannot be used; the message names the file and the fault."""
