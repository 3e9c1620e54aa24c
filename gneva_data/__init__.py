"""gneva_data: raw readers, the unified Sample, caches and the torch Dataset."""
