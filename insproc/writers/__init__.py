"""Writers: solution files (CSV, MCAP, JSON summary, reports), which read only insproc.solution,
and simulated logs written back as CSV log folders."""
