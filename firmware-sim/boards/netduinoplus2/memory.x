/* Memory map of the firmware on the STM32F405RG, as on the real part (QEMU netduinoplus2 maps the
 * same flash; it gives 192 KiB of SRAM where the part has 128 KiB plus 64 KiB of CCM, which
 * is left unused). cortex-m-rt's link.x includes this file.
 *
 * FLASH  code in flash sectors 0-4 (4 x 16 KiB + 64 KiB) at 0x0800_0000: 128 KiB.
 * MODEL  the model partition: sectors 5-11 (7 x 128 KiB) from 0x0802_0000, 896 KiB, flashed
 *        on their own (`probe-rs download --binary-format bin --base-address 0x08020000`;
 *        QEMU: `-device loader,file=<blob>,addr=0x08020000,force-raw=on`). Reflashing a
 *        policy erases only these sectors.
 *
 * The RAM is split in two (the same 32 KiB for statics and stack on every board):
 * RAM    32 KiB at 0x20000000: .data, .bss and the stack (cortex-m-rt puts it at the top of this
 *        region, growing down; `paint-stack` measures its high-water mark). The statics are
 *        a few dozen bytes; the deepest stack measured is about 18 KiB (boot: blob check and
 *        model build).
 * ARENA  0x20008000, 96K: the rest of SRAM1 + SRAM2 (128 KiB on the part). Nothing is linked here: the whole region is
 *        the policy's working memory (sfp_firmware::arena), so any blob whose arena fits runs
 *        without a rebuild; the host reads the room from `_sfp_arena_start`/`_sfp_arena_end`
 *        (sfp-harness refuses a blob that does not fit, naming the need and the room, before
 *        QEMU starts) and `sfp-export inspect` prints it per board.
 */
MEMORY
{
  FLASH : ORIGIN = 0x08000000, LENGTH = 128K
  MODEL : ORIGIN = 0x08020000, LENGTH = 896K
  RAM   : ORIGIN = 0x20000000, LENGTH = 32K
  ARENA : ORIGIN = 0x20008000, LENGTH = 96K
}

_model_start = ORIGIN(MODEL);
_model_end = ORIGIN(MODEL) + LENGTH(MODEL);

_sfp_ram_start = ORIGIN(RAM);
_sfp_ram_end = ORIGIN(RAM) + LENGTH(RAM);
_sfp_arena_start = ORIGIN(ARENA);
_sfp_arena_end = ORIGIN(ARENA) + LENGTH(ARENA);
ASSERT(_sfp_arena_start % 8 == 0, "the ARENA region must be 8-byte aligned");
ASSERT(ORIGIN(ARENA) >= ORIGIN(RAM) + LENGTH(RAM), "the ARENA region overlaps RAM");
