"""The sample cache: prep (raw → shards, index, manifest), records, reading, checking, locking."""
