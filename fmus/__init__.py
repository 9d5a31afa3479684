"""The FMUs' adapters and their build (`maglev_fmus.build_fmu`, `maglev build-fmus`).

The modules here are bundled into the FMUs, where they run under plain top-level names
(`maglev_fmi`, `native_memory`, ...: see `maglev_boot`); only the build is imported from
this package.
"""
