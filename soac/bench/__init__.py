"""``soac bench``: the paper's protocol on synthetic logs, and field throughput."""
