"""``handtrack devices``: which OpenNI2 sensors are connected, and what they can do."""

from __future__ import annotations

import warnings

import click

from drivers.errors import DeviceNotFoundError

REDIST_HELP = ("Folder holding libOpenNI2.so (default: $OPENNI2_REDIST, then the Debian/Ubuntu "
               "location of the libopenni2-0 package).")


def _modes_text(modes) -> str:
    return ", ".join(str(m) for m in modes) if modes else "none"


@click.command("devices")
@click.option("--device", "uri", metavar="URI", default=None,
              help="Describe only this device (e.g. 'Dummy', OpenNI2's test device, which is never "
                   "listed on its own).")
@click.option("--openni2-redist", "redist", metavar="DIR", default=None, help=REDIST_HELP)
def command(uri: str | None, redist: str | None) -> None:
    """List the connected depth cameras (OpenNI2 devices).

    For each device: its URI (give it to 'handtrack record --device'),
    vendor, name, USB vendor:product ids and the colour and depth video
    modes it offers (width x height @ frames per second, pixel format).

    Exits with status 1 and says so when no device is connected: check the
    USB cable and that the sensor gets power.
    """
    from drivers.openni2_device import describe_device, list_devices, open_openni2_device
    from drivers.openni2_lib import load_openni2

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if uri is None:
            infos = list_devices(redist)
        else:
            openni2 = load_openni2(redist)
            device = open_openni2_device(openni2, uri)
            try:
                infos = [describe_device(openni2, device)]
            finally:
                device.close()
    if not infos:
        raise DeviceNotFoundError("no OpenNI2 device connected (check the USB cable and power; "
                                  "'handtrack devices --device Dummy' shows OpenNI2's test device)")
    for k, info in enumerate(infos):
        if k:
            click.echo()
        click.echo(f"device {k + 1}: {info.uri}")
        click.echo(f"  vendor:       {info.vendor or '-'}")
        click.echo(f"  name:         {info.name or '-'}")
        click.echo(f"  USB id:       {info.usb_vendor_id:04x}:{info.usb_product_id:04x}")
        click.echo(f"  colour modes: {_modes_text(info.color_modes)}")
        click.echo(f"  depth modes:  {_modes_text(info.depth_modes)}")


__all__ = ["command", "REDIST_HELP"]
