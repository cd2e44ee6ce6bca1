"""A DataFlash ``.bin`` writer for tests, on pymavlink's own ``DFFormat`` / ``DFMessage``
(``get_msgbuf`` packs each message exactly as ``DFReader_binary`` expects it)."""
import struct

import numpy as np
from pymavlink.DFReader import DFFormat, DFMessage

FMT_TYPE = 0x80


class DataflashWriter:
    def __init__(self):
        self.fmt_fmt = DFFormat(FMT_TYPE, "FMT", 89, "BBnNZ", "Type,Length,Name,Format,Columns")
        self.formats, self.chunks = {}, []

    def define(self, name, fmt, columns):
        t = 0x81 + len(self.formats)
        f = DFFormat(t, name, 3 + struct.calcsize(DFFormat(t, name, 0, fmt, columns).msg_struct), fmt, columns)
        self.formats[name] = f
        self._put(self.fmt_fmt, [t, f.len, name, fmt, columns])

    def _put(self, fmt, values):
        buf = DFMessage(fmt, list(values), True, None).get_msgbuf()
        assert buf is not None and len(buf) == fmt.len, (fmt.name, values)
        self.chunks.append(buf)

    def write(self, name, **cols):
        """One message per row of the equally long column arrays (values in scaled units)."""
        f = self.formats[name]
        arrays = [np.broadcast_to(np.asarray(cols[c]), np.shape(cols[f.columns[0]])) for c in f.columns]
        mults = [m if m is not None else 1.0 for m in f.msg_mults]
        for row in zip(*arrays):
            # DFMessage holds raw (unscaled) values; get_msgbuf divides the scaled ones back
            self._put(f, [v / m if m != 1.0 else v for v, m in zip(row, mults)])

    def save(self, path):
        with open(path, "wb") as fh:
            fh.write(b"".join(self.chunks))
