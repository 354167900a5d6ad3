"""Errors a user can cause. The CLI prints them as one line (no traceback) and exits with code 2."""


class EmposeError(ValueError):
    """Base class for every error caused by bad input (files, arguments, data)."""


class ModelFileError(EmposeError):
    """A body-model or checkpoint file is missing, unreadable, or has wrong keys/shapes."""


class UnsafePickleError(ModelFileError):
    """A pickle asked for a global that the restricted unpickler does not allow."""


class InputError(EmposeError):
    """Wrong tensor shapes, NaN values, wrong counts, unknown names."""


class DataFileError(EmposeError):
    """A data file (EM-POSE npz, AMASS npz, bag) is missing keys, truncated or inconsistent."""
