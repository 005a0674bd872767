"""Writers: turn a :class:`insproc.log.Log` back into files."""
