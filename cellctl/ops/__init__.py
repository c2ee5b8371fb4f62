"""Operations: running, watching, recording and replaying the cell."""
