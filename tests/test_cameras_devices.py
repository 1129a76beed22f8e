"""Listing V4L2 devices from a fake /dev + /sys tree, and the ioctl struct layouts."""

from __future__ import annotations

import json
import os
import struct

from conftest import run_rig

from drivers import v4l2_devices as vd


def _fake_tree(tmp_path):
    dev, sys_ = tmp_path / "dev", tmp_path / "sys"
    (dev / "v4l" / "by-id").mkdir(parents=True)
    usb = sys_ / "devices" / "pci0000:00" / "usb1" / "1-2"
    for n, iface in ((0, "1-2:1.0"), (1, "1-2:1.0"), (2, None)):
        node_dir = sys_ / "class" / "video4linux" / f"video{n}"
        node_dir.mkdir(parents=True)
        (node_dir / "name").write_text("HD Pro Webcam C920\n" if n < 2 else "vivid\n")
        if iface:
            target = usb / iface / "video4linux" / f"video{n}"
            target.mkdir(parents=True, exist_ok=True)
            os.symlink(target, node_dir / "device")
        (dev / f"video{n}").touch()
    (usb / "idVendor").write_text("046d\n")
    (usb / "idProduct").write_text("082d\n")
    (usb / "serial").write_text("AAAA0000\n")
    os.symlink("../../video0", dev / "v4l" / "by-id" / "usb-046d_C920_AAAA0000-video-index0")
    os.symlink("../../video1", dev / "v4l" / "by-id" / "usb-046d_C920_AAAA0000-video-index1")
    return dev, sys_


def _query(node: str):
    if node.endswith("video1"):     # the UVC metadata node: no capture capability
        return {"capture": False, "card": "C920", "bus_info": "usb-1-2", "formats": []}
    return {"capture": True, "card": "C920", "bus_info": "usb-0000:00:14.0-2",
            "formats": [{"fourcc": "MJPG", "description": "Motion-JPEG",
                         "sizes": [[640, 480], [1280, 720]]}]}


def test_list_devices_uses_by_id_paths_sysfs_names_and_serials(tmp_path):
    dev, sys_ = _fake_tree(tmp_path)
    found = vd.list_devices(dev_root=str(dev), sys_root=str(sys_), query=_query,
                            use_pyusb=False)
    assert [d.node for d in found] == [str(dev / "video0"), str(dev / "video2")]
    c920, vivid = found
    assert c920.path == str(dev / "v4l" / "by-id" / "usb-046d_C920_AAAA0000-video-index0")
    assert c920.url() == f"v4l2://{c920.path}"
    assert (c920.name, c920.serial, c920.usb_id) == ("HD Pro Webcam C920", "AAAA0000",
                                                     "046d:082d")
    assert c920.formats[0]["fourcc"] == "MJPG"
    assert vivid.path == str(dev / "video2") and vivid.serial is None   # no USB, no by-id


def test_ioctl_struct_layouts_match_linux():
    assert vd.VIDIOC_QUERYCAP == 0x80685600
    assert vd.VIDIOC_ENUM_FMT == 0xC0405602
    assert vd.VIDIOC_ENUM_FRAMESIZES == 0xC02C564A
    cap = struct.pack("16s32s32sIII12x", b"uvcvideo", b"C920", b"usb-1-2", 0x60000,
                      0x84A00001, 0x04200001)
    assert vd.parse_capability(cap) == {"driver": "uvcvideo", "card": "C920",
                                        "bus_info": "usb-1-2", "version": 0x60000,
                                        "capture": True}
    meta_node = struct.pack("16s32s32sIII12x", b"uvcvideo", b"C920", b"", 0, 0x84A00001,
                            0x04800000)
    assert vd.parse_capability(meta_node)["capture"] is False
    mjpg = int.from_bytes(b"MJPG", "little")
    desc = struct.pack("III32sII12x", 0, 1, 1, b"Motion-JPEG", mjpg, 0)
    assert vd.parse_fmtdesc(desc)["fourcc"] == "MJPG"
    size = struct.pack("III6I8x", 0, mjpg, 1, 1280, 720, 0, 0, 0, 0)
    assert vd.parse_frmsize(size) == (1280, 720)
    assert vd.parse_frmsize(struct.pack("III6I8x", 0, mjpg, 3, 1, 1920, 1, 1, 1080, 1)) is None


def test_rig_cameras_list_on_this_machine():
    proc = run_rig("cameras", "list", "--json")
    assert proc.returncode == 0, proc.stderr
    cams = json.loads(proc.stdout)["cameras"]
    assert isinstance(cams, list)
    for c in cams:
        assert c["url"].startswith("v4l2://") and "formats" in c
