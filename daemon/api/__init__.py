"""The control API for the operator or a PLC: HTTP+JSON on 127.0.0.1 (or a unix socket), token auth."""
