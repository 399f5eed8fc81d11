"""KUKA RSI Ethernet: codec (pure), the 4 ms server, the KR C4 emulator, controller files."""
