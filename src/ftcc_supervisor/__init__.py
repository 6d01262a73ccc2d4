"""Fault-tolerant cooperative control (section 4.4): fault detection and diagnosis per UAV."""
