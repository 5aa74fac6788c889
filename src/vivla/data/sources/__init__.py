"""Episode sources: simulator generators and importers of other formats."""
