"""PACA's contract: what a robot needs, importable with protobuf, pydantic, numpy and Pillow alone.

`paca.proto` and its generated `paca_pb2` (the zenoh wire), `http` (the HTTP APIs' models), `convert`
(messages <-> numpy, keys, ids, statuses), `wire` (a message's shape checked before it is parsed),
`identity` and `session` (a participant's folder from `paca certs` and its zenoh configuration; zenoh
is imported when a session is configured). Of the library it uses only `paca.errors`, `paca.limits`,
`paca.words` and `paca.codec`, which need nothing more (tests/test_layout.py holds this).
"""
