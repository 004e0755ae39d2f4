"""Model zoo: rendering primitives, the CodeNeRF-style decoder and the methods built on them."""
