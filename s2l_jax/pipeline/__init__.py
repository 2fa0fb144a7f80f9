"""The integration layer: the main job's stages, caching and lineage, reports, sweeps and figures."""
