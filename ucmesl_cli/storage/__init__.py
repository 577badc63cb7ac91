"""ucmesl_cli.storage: the versioned HDF5 file formats (see ``docs/archive-format.md``).

``ucmesl_cli.storage.hdf5`` holds the helpers every format shares (atomic writes, the header,
checked opening); ``ucmesl_cli.storage.archive_file`` the skill-archive and normalisation
formats.
"""

from ucmesl_cli.storage.hdf5 import ArchiveError, atomic_write, open_checked, write_header

__all__ = ["ArchiveError", "atomic_write", "open_checked", "write_header"]
