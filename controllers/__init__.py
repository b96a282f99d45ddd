"""Balance controllers: the shared interface, classic and robust TSID."""
