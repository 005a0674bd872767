"""Physics and geometry: Earth model, attitude algebra, strapdown mechanization. No I/O, no filter."""
