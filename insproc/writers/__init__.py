"""Writers: solution files (CSV, MCAP, JSON summary, reports), and logs back to CSV folders."""
