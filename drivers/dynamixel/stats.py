"""Traffic counters of a bus: what a control cycle costs on the wire."""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["BusStats", "instrument"]


@dataclass
class BusStats:
    """Traffic counters: instruction packets/bytes sent, status packets/bytes received."""

    tx_packets: int = 0
    tx_bytes: int = 0
    rx_packets: int = 0
    rx_bytes: int = 0
    retries: int = 0
    reopens: int = 0
    extra: dict[str, int] = field(default_factory=dict)

    def snapshot(self) -> dict[str, int]:
        return {"tx_packets": self.tx_packets, "tx_bytes": self.tx_bytes,
                "rx_packets": self.rx_packets, "rx_bytes": self.rx_bytes,
                "retries": self.retries, "reopens": self.reopens}


def instrument(port, stats: BusStats) -> None:
    """Count every packet written to and every byte read from ``port`` (any PortHandler)."""
    write, read = port.writePort, port.readPort

    def counted_write(packet):
        n = write(packet)
        stats.tx_packets += 1
        stats.tx_bytes += len(packet)
        return n

    def counted_read(length):
        data = read(length)
        stats.rx_bytes += len(data)
        return data

    port.writePort, port.readPort = counted_write, counted_read
