"""The sample cache: prep (raw files → shards + index + manifest), reading, checking, locking."""
