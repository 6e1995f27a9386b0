"""The solver's kernels: numba, allocation-free, status codes; each module maps to one C file of a
port. ``firmware_ref.solver`` gathers the entry points a host calls."""
