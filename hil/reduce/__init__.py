"""hil.reduce: reduced-order external equivalent (coherency, Kron reduction, RLS-identified FDNE); see docs/reduction.md."""
