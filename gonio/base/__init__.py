"""The foundation every layer stands on: gonio's error types (one clear line
naming the file, the field and the fix), atomic file writes and checksums, and
reading TOML without evaluating it. Imports nothing of gonio above it."""
