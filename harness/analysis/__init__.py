"""Analysis: reports in the paper's layout, comparisons of batches, the paper's Tables 2-3."""
