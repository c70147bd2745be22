"""MAVSDK (v4, an independent client) flies the simulated PX4: if it cannot, the simulator is not PX4-like."""

import asyncio

# mavsdk is a [test] dependency (the node never imports it): missing, this fails, it is not skipped.
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action.action import ActionAsync
from mavsdk.asyncio.plugins.offboard.offboard import OffboardAsync
from mavsdk.asyncio.plugins.telemetry.telemetry import TelemetryAsync
from mavsdk.plugins.offboard import Attitude
from mavsdk.plugins.telemetry import FlightMode

from tests.sitl_helpers import free_udp_port, running_sitl


async def _first(gen, pred=lambda x: True, timeout=10.0):
    async def go():
        async for item in gen:
            if pred(item):
                return item
    return await asyncio.wait_for(go(), timeout)


async def fly(port, srv):
    cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=10.0)
        assert system is not None, "MAVSDK found no autopilot"
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        pv = await _first(tel.subscribe_position_velocity_ned())
        assert abs(pv.position.down_m) < 0.05
        assert not await _first(tel.subscribe_armed())
        await act.arm()
        assert await _first(tel.subscribe_armed(), lambda a: a)
        hover = srv.ap.params["MPC_THR_HOVER"][0]
        for _ in range(30):  # PX4 wants the stream before OFFBOARD
            await off.set_attitude(Attitude(0.0, 0.0, 0.0, hover + 0.12))
            await asyncio.sleep(0.05)
        await off.start()
        await _first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD)
        await _first(tel.subscribe_position_velocity_ned(), lambda p: p.position.down_m < -1.0, timeout=15)
        await off.set_attitude(Attitude(0.0, 0.0, 0.0, hover))
        await off.stop()  # PX4 goes to Hold
        await _first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD)
        await act.land()
        await _first(tel.subscribe_armed(), lambda a: not a, timeout=30)
        pv = await _first(tel.subscribe_position_velocity_ned())
        return pv.position.down_m


def test_mavsdk_connects_arms_flies_offboard_and_lands():
    port = free_udp_port()
    with running_sitl(remote_port=port, client=False) as (_, srv):
        final_down = asyncio.run(asyncio.wait_for(fly(port, srv), 90))
        assert abs(final_down) < 0.05
        assert not srv.ap.armed and srv.ap.landed()
        assert srv.ap._took_off
