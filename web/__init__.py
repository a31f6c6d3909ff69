"""The browser side: the Viser 3-D scene publisher and the static operator dashboard."""
