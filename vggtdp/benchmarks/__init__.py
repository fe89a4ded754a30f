"""Latency and throughput measurements that write JSON."""
