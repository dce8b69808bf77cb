"""PACA's contract: the HTTP models (`proto.http`) and, on the zenoh wire, `paca.proto`."""
