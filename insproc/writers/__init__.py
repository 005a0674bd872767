"""Writers: solution files (CSV, MCAP, JSON summary, reports). They read only insproc.solution."""
