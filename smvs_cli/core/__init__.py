"""The paper's mathematics, pure numpy: no IO, no threads, no clocks."""
