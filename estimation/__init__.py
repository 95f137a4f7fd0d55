"""estimation: see its issue; this package is not built yet."""
