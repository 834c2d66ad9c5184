/* Memory map of the firmware on QEMU mps2-an505 (Cortex-M33 in the IoTKit subsystem). The core
 * boots Secure with the SAU off, so everything is accessed through the Secure aliases and no
 * MPC or PPC needs setting up (the firmware runs privileged). cortex-m-rt's link.x includes it.
 *
 * FLASH  code at the Secure alias of SSRAM-0, 0x1000_0000 (INITSVTOR): 256 KiB.
 * MODEL  the model partition: the rest of SSRAM-0's 4 MiB, 3.75 MiB (QEMU:
 *        `-device loader,file=<blob>,addr=0x10040000,force-raw=on`).
 *
 * The RAM is split in two (the same 32 KiB for statics and stack on every board):
 * RAM    32 KiB at 0x38000000: .data, .bss and the stack (cortex-m-rt puts it at the top of this
 *        region, growing down; `paint-stack` measures its high-water mark). The statics are
 *        a few dozen bytes; the deepest stack measured is about 18 KiB (boot: blob check and
 *        model build).
 * ARENA  0x38008000, 4064K: the rest of SSRAM-1's 4 MiB at its Secure alias. Nothing is linked here: the whole region is
 *        the policy's working memory (sfp_firmware::arena), so any blob whose arena fits runs
 *        without a rebuild; the host reads the room from `_sfp_arena_start`/`_sfp_arena_end`
 *        (sfp-harness refuses a blob that does not fit, naming the need and the room, before
 *        QEMU starts) and `sfp-export inspect` prints it per board.
 */
MEMORY
{
  FLASH : ORIGIN = 0x10000000, LENGTH = 256K
  MODEL : ORIGIN = 0x10040000, LENGTH = 3840K
  RAM   : ORIGIN = 0x38000000, LENGTH = 32K
  ARENA : ORIGIN = 0x38008000, LENGTH = 4064K
}

_model_start = ORIGIN(MODEL);
_model_end = ORIGIN(MODEL) + LENGTH(MODEL);

_sfp_ram_start = ORIGIN(RAM);
_sfp_ram_end = ORIGIN(RAM) + LENGTH(RAM);
_sfp_arena_start = ORIGIN(ARENA);
_sfp_arena_end = ORIGIN(ARENA) + LENGTH(ARENA);
ASSERT(_sfp_arena_start % 8 == 0, "the ARENA region must be 8-byte aligned");
ASSERT(ORIGIN(ARENA) >= ORIGIN(RAM) + LENGTH(RAM), "the ARENA region overlaps RAM");
