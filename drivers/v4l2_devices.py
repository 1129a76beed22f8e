"""Find V4L2 cameras: stable ``/dev/v4l/by-id`` path, name, USB serial number, formats.

Names and serial numbers come from sysfs (``/sys/class/video4linux/videoN/name``, the
``serial`` file of the USB device above it), falling back to pyusb when sysfs has no serial
(and the user may open the device). Formats and frame sizes come from the V4L2 ioctls
``VIDIOC_QUERYCAP``, ``VIDIOC_ENUM_FMT`` and ``VIDIOC_ENUM_FRAMESIZES``; UVC cameras expose a
second, metadata-only node per camera, which is left out (it has no video-capture capability).
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
import struct
from dataclasses import asdict, dataclass, field
from pathlib import Path

__all__ = ["V4L2Device", "list_devices", "parse_capability", "parse_fmtdesc",
           "parse_frmsize"]

log = logging.getLogger(__name__)


def _iowr(nr: int, size: int, read_only: bool = False) -> int:
    # Linux _IOC(dir, 'V', nr, size): dir in bits 30-31 (2 = read, 3 = read|write)
    direction = 2 if read_only else 3
    return (direction << 30) | (size << 16) | (ord("V") << 8) | nr


_CAP_FMT = "16s32s32sIII12x"          # struct v4l2_capability (104 bytes)
_FMTDESC_FMT = "III32sII12x"          # struct v4l2_fmtdesc (64 bytes)
_FRMSIZE_FMT = "III6I8x"              # struct v4l2_frmsizeenum (44 bytes)
VIDIOC_QUERYCAP = _iowr(0, struct.calcsize(_CAP_FMT), read_only=True)
VIDIOC_ENUM_FMT = _iowr(2, struct.calcsize(_FMTDESC_FMT))
VIDIOC_ENUM_FRAMESIZES = _iowr(74, struct.calcsize(_FRMSIZE_FMT))
V4L2_CAP_VIDEO_CAPTURE = 0x1
V4L2_CAP_DEVICE_CAPS = 0x80000000
V4L2_BUF_TYPE_VIDEO_CAPTURE = 1
V4L2_FRMSIZE_TYPE_DISCRETE = 1


@dataclass
class V4L2Device:
    """One video-capture node."""

    path: str                      # stable /dev/v4l/by-id path when there is one
    node: str                      # /dev/videoN
    name: str
    serial: str | None = None
    usb_id: str | None = None      # "vid:pid"
    bus_info: str | None = None
    formats: list[dict] = field(default_factory=list)   # {"fourcc", "description", "sizes"}

    def url(self) -> str:
        return f"v4l2://{self.path}"

    def as_dict(self) -> dict:
        d = asdict(self)
        d["url"] = self.url()
        return d


def parse_capability(buf: bytes) -> dict:
    """Decode a ``struct v4l2_capability``."""
    driver, card, bus, version, caps, device_caps = struct.unpack(_CAP_FMT, buf)
    effective = device_caps if caps & V4L2_CAP_DEVICE_CAPS else caps
    return {"driver": _cstr(driver), "card": _cstr(card), "bus_info": _cstr(bus),
            "version": version, "capture": bool(effective & V4L2_CAP_VIDEO_CAPTURE)}


def parse_fmtdesc(buf: bytes) -> dict:
    """Decode a ``struct v4l2_fmtdesc``: fourcc and description."""
    _index, _type, _flags, desc, pixfmt, _mbus = struct.unpack(_FMTDESC_FMT, buf)
    fourcc = "".join(chr((pixfmt >> (8 * i)) & 0xFF) for i in range(4)).rstrip("\x00 ")
    return {"fourcc": fourcc, "description": _cstr(desc), "pixelformat": pixfmt}


def parse_frmsize(buf: bytes) -> tuple[int, int] | None:
    """Decode a ``struct v4l2_frmsizeenum``: (width, height) of a discrete size, else None."""
    _index, _fmt, kind, a, b, *_rest = struct.unpack(_FRMSIZE_FMT, buf)
    return (a, b) if kind == V4L2_FRMSIZE_TYPE_DISCRETE else None


def _cstr(b: bytes) -> str:
    return b.split(b"\x00", 1)[0].decode("utf-8", "replace")


def query_node(node: str) -> dict | None:
    """Capabilities and formats of ``node`` via ioctls; None when it cannot be opened."""
    try:
        fd = os.open(node, os.O_RDWR | os.O_NONBLOCK)
    except OSError as exc:
        log.debug("%s: cannot open: %s", node, exc)
        return None
    try:
        buf = bytearray(struct.calcsize(_CAP_FMT))
        fcntl.ioctl(fd, VIDIOC_QUERYCAP, buf)
        info = parse_capability(bytes(buf))
        formats = []
        if info["capture"]:
            for i in range(64):
                desc = bytearray(struct.pack(_FMTDESC_FMT, i, V4L2_BUF_TYPE_VIDEO_CAPTURE, 0,
                                             b"", 0, 0))
                try:
                    fcntl.ioctl(fd, VIDIOC_ENUM_FMT, desc)
                except OSError:
                    break
                f = parse_fmtdesc(bytes(desc))
                f["sizes"] = _sizes(fd, f.pop("pixelformat"))
                formats.append(f)
        info["formats"] = formats
        return info
    except OSError as exc:
        log.debug("%s: not a V4L2 device: %s", node, exc)
        return None
    finally:
        os.close(fd)


def _sizes(fd: int, pixfmt: int) -> list[list[int]]:
    out = []
    for i in range(256):
        buf = bytearray(struct.pack(_FRMSIZE_FMT, i, pixfmt, 0, 0, 0, 0, 0, 0, 0))
        try:
            fcntl.ioctl(fd, VIDIOC_ENUM_FRAMESIZES, buf)
        except OSError:
            break
        wh = parse_frmsize(bytes(buf))
        if wh is None:          # stepwise/continuous: report the range's two ends
            _i, _f, _k, wmin, wmax, _ws, hmin, hmax, _hs = struct.unpack(_FRMSIZE_FMT, buf)
            out += [[wmin, hmin], [wmax, hmax]]
            break
        out.append(list(wh))
    return out


def _usb_info(sys_node: Path) -> tuple[str | None, str | None]:
    """(serial, "vid:pid") from the USB device directory above a video4linux node."""
    try:
        d = (sys_node / "device").resolve()
    except OSError:
        return None, None
    for parent in [d, *d.parents]:
        if (parent / "idVendor").is_file():
            vid = _read(parent / "idVendor")
            pid = _read(parent / "idProduct")
            usb_id = f"{vid}:{pid}" if vid and pid else None
            return _read(parent / "serial"), usb_id
        if parent == parent.parent or str(parent) == "/sys":
            break
    return None, None


def _usb_serial_pyusb(usb_id: str | None) -> str | None:
    # pyusb reads the serial string descriptor; needs permission on /dev/bus/usb.
    if not usb_id:
        return None
    try:
        import usb.core
        import usb.util
        vid, pid = (int(x, 16) for x in usb_id.split(":"))
        dev = usb.core.find(idVendor=vid, idProduct=pid)
        if dev is None or not dev.iSerialNumber:
            return None
        return usb.util.get_string(dev, dev.iSerialNumber)
    except Exception as exc:  # no backend, no permission: the serial is simply unknown
        log.debug("pyusb could not read the serial of %s: %s", usb_id, exc)
        return None


def _read(p: Path) -> str | None:
    with contextlib.suppress(OSError, UnicodeDecodeError):
        return p.read_text().strip() or None
    return None


def list_devices(*, dev_root: str = "/dev", sys_root: str = "/sys",
                 query=query_node, use_pyusb: bool = True) -> list[V4L2Device]:
    """Every video-capture node, with its stable by-id path where udev made one.

    ``dev_root``, ``sys_root`` and ``query`` are parameters so tests can lay out a fake tree.
    """
    by_id: dict[str, str] = {}
    id_dir = Path(dev_root) / "v4l" / "by-id"
    if id_dir.is_dir():
        for link in sorted(id_dir.iterdir()):
            with contextlib.suppress(OSError):
                target = os.path.normpath(os.path.join(id_dir, os.readlink(link)))
                by_id.setdefault(os.path.basename(target), str(link))
    sys_class = Path(sys_root) / "class" / "video4linux"
    nodes = sorted(sys_class.iterdir(), key=lambda p: _node_number(p.name)) \
        if sys_class.is_dir() else []
    out = []
    for sys_node in nodes:
        if not sys_node.name.startswith("video"):
            continue
        node = str(Path(dev_root) / sys_node.name)
        info = query(node)
        if info is None or not info.get("capture"):
            continue
        serial, usb_id = _usb_info(sys_node)
        if serial is None and use_pyusb:
            serial = _usb_serial_pyusb(usb_id)
        out.append(V4L2Device(
            path=by_id.get(sys_node.name, node), node=node,
            name=_read(sys_node / "name") or info.get("card") or sys_node.name,
            serial=serial, usb_id=usb_id, bus_info=info.get("bus_info"),
            formats=info.get("formats", [])))
    return out


def _node_number(name: str) -> int:
    digits = "".join(c for c in name if c.isdigit())
    return int(digits) if digits else -1
