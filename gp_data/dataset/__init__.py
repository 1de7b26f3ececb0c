"""The data-set format and its owners: schemas, atomic writer, shard writer, reader, build and filter."""
