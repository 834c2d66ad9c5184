/* Memory map of the firmware, shared by the QEMU target (mps2-an500, the AN386 layout) and the budget it must
 * meet on a real part. cortex-m-rt's link.x includes this file.
 *
 * FLASH  code, read-only data and .data initialisers. 256 KiB: the firmware is built once
 *        and never grows with the model.
 * MODEL  the model partition: one blob, flashed on its own at ORIGIN(MODEL) (QEMU:
 *        `-device loader,file=<blob>,addr=0x00040000,force-raw=on`). Nothing is linked here.
 *        In QEMU it runs to the end of the 4 MiB ZBT SSRAM1 that mps2-an500 maps at 0, so
 *        f32 blobs of up to 3.75 MiB load; on the STM32F405 it is the 896 KiB after 128 KiB of
 *        code (sectors 5-11 at 0x0802_0000, boards/netduinoplus2/memory.x).
 *
 * The RAM is split in two (the same 32 KiB for statics and stack on every board):
 * RAM    32 KiB at 0x20000000: .data, .bss and the stack (cortex-m-rt puts it at the top of this
 *        region, growing down; `paint-stack` measures its high-water mark). The statics are
 *        a few dozen bytes; the deepest stack measured is about 18 KiB (boot: blob check and
 *        model build).
 * ARENA  0x20008000, 4064K: the rest of the 4 MiB SRAM QEMU maps at 0x2000_0000 (the FPGA image has as much). Nothing is linked here: the whole region is
 *        the policy's working memory (sfp_firmware::arena), so any blob whose arena fits runs
 *        without a rebuild; the host reads the room from `_sfp_arena_start`/`_sfp_arena_end`
 *        (sfp-harness refuses a blob that does not fit, naming the need and the room, before
 *        QEMU starts) and `sfp-export inspect` prints it per board.
 */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 256K
  MODEL : ORIGIN = 0x00040000, LENGTH = 3840K
  RAM   : ORIGIN = 0x20000000, LENGTH = 32K
  ARENA : ORIGIN = 0x20008000, LENGTH = 4064K
}

_model_start = ORIGIN(MODEL);
_model_end = ORIGIN(MODEL) + LENGTH(MODEL);

_sfp_ram_start = ORIGIN(RAM);
_sfp_ram_end = ORIGIN(RAM) + LENGTH(RAM);
_sfp_arena_start = ORIGIN(ARENA);
_sfp_arena_end = ORIGIN(ARENA) + LENGTH(ARENA);
ASSERT(_sfp_arena_start % 8 == 0, "the ARENA region must be 8-byte aligned");
ASSERT(ORIGIN(ARENA) >= ORIGIN(RAM) + LENGTH(RAM), "the ARENA region overlaps RAM");
