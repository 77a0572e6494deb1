//! `exp` and `ln` with the same bits on every CPU.
//!
//! `f64::exp` and `f64::ln` call the C library, and glibc picks at run time between builds of
//! its functions with and without fused multiply-adds: a CPU without FMA (x86-64 before
//! Haswell) gets results that differ in the last bit, so a run there learns a different belief.
//! These are glibc 2.36's algorithms (from Arm's optimized-routines, MIT OR Apache-2.0), with
//! its tables and with a fused multiply-add exactly where glibc's FMA build has one (read from
//! its machine code), so they return glibc's bits of a CPU with FMA (x86-64 since Haswell,
//! aarch64) on every CPU: where the CPU has no FMA, `f64::mul_add` is glibc's correctly rounded
//! software `fma`. Tested against the C library on such CPUs and, under qemu, on one without.

/// `a * b + c` with one rounding.
#[inline(always)]
fn fma(a: f64, b: f64, c: f64) -> f64 {
    a.mul_add(b, c)
}

/// glibc 2.36's `__exp_data`: `invln2N`, `negln2hiN`, `negln2loN`, `poly[4]` (C2..C5), `shift`,
/// `exp2_shift`, `exp2_poly[5]` (unused here), then `tab[256]` (tail and scale bits of 2^(i/128)).
const EXP_DATA: [u64; 270] = [
    0x40671547652b82fe,
    0xbf762e42fefa0000,
    0xbd0cf79abc9e3b3a,
    0x3fdffffffffffdbd,
    0x3fc555555555543c,
    0x3fa55555cf172b91,
    0x3f81111167a4d017,
    0x4338000000000000,
    0x42c8000000000000,
    0x3fe62e42fefa39ef,
    0x3fcebfbdff82c424,
    0x3fac6b08d70cf4b5,
    0x3f83b2abd24650cc,
    0x3f55d7e09b4e3a84,
    0x0000000000000000,
    0x3ff0000000000000,
    0x3c9b3b4f1a88bf6e,
    0x3feff63da9fb3335,
    0xbc7160139cd8dc5d,
    0x3fefec9a3e778061,
    0xbc905e7a108766d1,
    0x3fefe315e86e7f85,
    0x3c8cd2523567f613,
    0x3fefd9b0d3158574,
    0xbc8bce8023f98efa,
    0x3fefd06b29ddf6de,
    0x3c60f74e61e6c861,
    0x3fefc74518759bc8,
    0x3c90a3e45b33d399,
    0x3fefbe3ecac6f383,
    0x3c979aa65d837b6d,
    0x3fefb5586cf9890f,
    0x3c8eb51a92fdeffc,
    0x3fefac922b7247f7,
    0x3c3ebe3d702f9cd1,
    0x3fefa3ec32d3d1a2,
    0xbc6a033489906e0b,
    0x3fef9b66affed31b,
    0xbc9556522a2fbd0e,
    0x3fef9301d0125b51,
    0xbc5080ef8c4eea55,
    0x3fef8abdc06c31cc,
    0xbc91c923b9d5f416,
    0x3fef829aaea92de0,
    0x3c80d3e3e95c55af,
    0x3fef7a98c8a58e51,
    0xbc801b15eaa59348,
    0x3fef72b83c7d517b,
    0xbc8f1ff055de323d,
    0x3fef6af9388c8dea,
    0x3c8b898c3f1353bf,
    0x3fef635beb6fcb75,
    0xbc96d99c7611eb26,
    0x3fef5be084045cd4,
    0x3c9aecf73e3a2f60,
    0x3fef54873168b9aa,
    0xbc8fe782cb86389d,
    0x3fef4d5022fcd91d,
    0x3c8a6f4144a6c38d,
    0x3fef463b88628cd6,
    0x3c807a05b0e4047d,
    0x3fef3f49917ddc96,
    0x3c968efde3a8a894,
    0x3fef387a6e756238,
    0x3c875e18f274487d,
    0x3fef31ce4fb2a63f,
    0x3c80472b981fe7f2,
    0x3fef2b4565e27cdd,
    0xbc96b87b3f71085e,
    0x3fef24dfe1f56381,
    0x3c82f7e16d09ab31,
    0x3fef1e9df51fdee1,
    0xbc3d219b1a6fbffa,
    0x3fef187fd0dad990,
    0x3c8b3782720c0ab4,
    0x3fef1285a6e4030b,
    0x3c6e149289cecb8f,
    0x3fef0cafa93e2f56,
    0x3c834d754db0abb6,
    0x3fef06fe0a31b715,
    0x3c864201e2ac744c,
    0x3fef0170fc4cd831,
    0x3c8fdd395dd3f84a,
    0x3feefc08b26416ff,
    0xbc86a3803b8e5b04,
    0x3feef6c55f929ff1,
    0xbc924aedcc4b5068,
    0x3feef1a7373aa9cb,
    0xbc9907f81b512d8e,
    0x3feeecae6d05d866,
    0xbc71d1e83e9436d2,
    0x3feee7db34e59ff7,
    0xbc991919b3ce1b15,
    0x3feee32dc313a8e5,
    0x3c859f48a72a4c6d,
    0x3feedea64c123422,
    0xbc9312607a28698a,
    0x3feeda4504ac801c,
    0xbc58a78f4817895b,
    0x3feed60a21f72e2a,
    0xbc7c2c9b67499a1b,
    0x3feed1f5d950a897,
    0x3c4363ed60c2ac11,
    0x3feece086061892d,
    0x3c9666093b0664ef,
    0x3feeca41ed1d0057,
    0x3c6ecce1daa10379,
    0x3feec6a2b5c13cd0,
    0x3c93ff8e3f0f1230,
    0x3feec32af0d7d3de,
    0x3c7690cebb7aafb0,
    0x3feebfdad5362a27,
    0x3c931dbdeb54e077,
    0x3feebcb299fddd0d,
    0xbc8f94340071a38e,
    0x3feeb9b2769d2ca7,
    0xbc87deccdc93a349,
    0x3feeb6daa2cf6642,
    0xbc78dec6bd0f385f,
    0x3feeb42b569d4f82,
    0xbc861246ec7b5cf6,
    0x3feeb1a4ca5d920f,
    0x3c93350518fdd78e,
    0x3feeaf4736b527da,
    0x3c7b98b72f8a9b05,
    0x3feead12d497c7fd,
    0x3c9063e1e21c5409,
    0x3feeab07dd485429,
    0x3c34c7855019c6ea,
    0x3feea9268a5946b7,
    0x3c9432e62b64c035,
    0x3feea76f15ad2148,
    0xbc8ce44a6199769f,
    0x3feea5e1b976dc09,
    0xbc8c33c53bef4da8,
    0x3feea47eb03a5585,
    0xbc845378892be9ae,
    0x3feea34634ccc320,
    0xbc93cedd78565858,
    0x3feea23882552225,
    0x3c5710aa807e1964,
    0x3feea155d44ca973,
    0xbc93b3efbf5e2228,
    0x3feea09e667f3bcd,
    0xbc6a12ad8734b982,
    0x3feea012750bdabf,
    0xbc6367efb86da9ee,
    0x3fee9fb23c651a2f,
    0xbc80dc3d54e08851,
    0x3fee9f7df9519484,
    0xbc781f647e5a3ecf,
    0x3fee9f75e8ec5f74,
    0xbc86ee4ac08b7db0,
    0x3fee9f9a48a58174,
    0xbc8619321e55e68a,
    0x3fee9feb564267c9,
    0x3c909ccb5e09d4d3,
    0x3feea0694fde5d3f,
    0xbc7b32dcb94da51d,
    0x3feea11473eb0187,
    0x3c94ecfd5467c06b,
    0x3feea1ed0130c132,
    0x3c65ebe1abd66c55,
    0x3feea2f336cf4e62,
    0xbc88a1c52fb3cf42,
    0x3feea427543e1a12,
    0xbc9369b6f13b3734,
    0x3feea589994cce13,
    0xbc805e843a19ff1e,
    0x3feea71a4623c7ad,
    0xbc94d450d872576e,
    0x3feea8d99b4492ed,
    0x3c90ad675b0e8a00,
    0x3feeaac7d98a6699,
    0x3c8db72fc1f0eab4,
    0x3feeace5422aa0db,
    0xbc65b6609cc5e7ff,
    0x3feeaf3216b5448c,
    0x3c7bf68359f35f44,
    0x3feeb1ae99157736,
    0xbc93091fa71e3d83,
    0x3feeb45b0b91ffc6,
    0xbc5da9b88b6c1e29,
    0x3feeb737b0cdc5e5,
    0xbc6c23f97c90b959,
    0x3feeba44cbc8520f,
    0xbc92434322f4f9aa,
    0x3feebd829fde4e50,
    0xbc85ca6cd7668e4b,
    0x3feec0f170ca07ba,
    0x3c71affc2b91ce27,
    0x3feec49182a3f090,
    0x3c6dd235e10a73bb,
    0x3feec86319e32323,
    0xbc87c50422622263,
    0x3feecc667b5de565,
    0x3c8b1c86e3e231d5,
    0x3feed09bec4a2d33,
    0xbc91bbd1d3bcbb15,
    0x3feed503b23e255d,
    0x3c90cc319cee31d2,
    0x3feed99e1330b358,
    0x3c8469846e735ab3,
    0x3feede6b5579fdbf,
    0xbc82dfcd978e9db4,
    0x3feee36bbfd3f37a,
    0x3c8c1a7792cb3387,
    0x3feee89f995ad3ad,
    0xbc907b8f4ad1d9fa,
    0x3feeee07298db666,
    0xbc55c3d956dcaeba,
    0x3feef3a2b84f15fb,
    0xbc90a40e3da6f640,
    0x3feef9728de5593a,
    0xbc68d6f438ad9334,
    0x3feeff76f2fb5e47,
    0xbc91eee26b588a35,
    0x3fef05b030a1064a,
    0x3c74ffd70a5fddcd,
    0x3fef0c1e904bc1d2,
    0xbc91bdfbfa9298ac,
    0x3fef12c25bd71e09,
    0x3c736eae30af0cb3,
    0x3fef199bdd85529c,
    0x3c8ee3325c9ffd94,
    0x3fef20ab5fffd07a,
    0x3c84e08fd10959ac,
    0x3fef27f12e57d14b,
    0x3c63cdaf384e1a67,
    0x3fef2f6d9406e7b5,
    0x3c676b2c6c921968,
    0x3fef3720dcef9069,
    0xbc808a1883ccb5d2,
    0x3fef3f0b555dc3fa,
    0xbc8fad5d3ffffa6f,
    0x3fef472d4a07897c,
    0xbc900dae3875a949,
    0x3fef4f87080d89f2,
    0x3c74a385a63d07a7,
    0x3fef5818dcfba487,
    0xbc82919e2040220f,
    0x3fef60e316c98398,
    0x3c8e5a50d5c192ac,
    0x3fef69e603db3285,
    0x3c843a59ac016b4b,
    0x3fef7321f301b460,
    0xbc82d52107b43e1f,
    0x3fef7c97337b9b5f,
    0xbc892ab93b470dc9,
    0x3fef864614f5a129,
    0x3c74b604603a88d3,
    0x3fef902ee78b3ff6,
    0x3c83c5ec519d7271,
    0x3fef9a51fbc74c83,
    0xbc8ff7128fd391f0,
    0x3fefa4afa2a490da,
    0xbc8dae98e223747d,
    0x3fefaf482d8e67f1,
    0x3c8ec3bc41aa2008,
    0x3fefba1bee615a27,
    0x3c842b94c3a9eb32,
    0x3fefc52b376bba97,
    0x3c8a64a931d185ee,
    0x3fefd0765b6e4540,
    0xbc8e37bae43be3ed,
    0x3fefdbfdad9cbe14,
    0x3c77893b4d91cd9d,
    0x3fefe7c1819e90d8,
    0x3c5305c14160cc89,
    0x3feff3c22b8f71f1,
];

/// glibc 2.36's `__log_data`: `ln2hi`, `ln2lo`, `poly[5]` (A0..A4), `poly1[11]` (B0..B10), then
/// `tab[128]` as (`invc`, `logc`) pairs.
const LOG_DATA: [u64; 274] = [
    0x3fe62e42fefa3800,
    0x3d2ef35793c76730,
    0xbfe0000000000001,
    0x3fd555555551305b,
    0xbfcfffffffeb4590,
    0x3fc999b324f10111,
    0xbfc55575e506c89f,
    0xbfe0000000000000,
    0x3fd5555555555577,
    0xbfcffffffffffdcb,
    0x3fc999999995dd0c,
    0xbfc55555556745a7,
    0x3fc24924a344de30,
    0xbfbfffffa4423d65,
    0x3fbc7184282ad6ca,
    0xbfb999eb43b068ff,
    0x3fb78182f7afd085,
    0xbfb5521375d145cd,
    0x3ff734f0c3e0de9f,
    0xbfd7cc7f79e69000,
    0x3ff713786a2ce91f,
    0xbfd76feec20d0000,
    0x3ff6f26008fab5a0,
    0xbfd713e31351e000,
    0x3ff6d1a61f138c7d,
    0xbfd6b85b38287800,
    0x3ff6b1490bc5b4d1,
    0xbfd65d5590807800,
    0x3ff69147332f0cba,
    0xbfd602d076180000,
    0x3ff6719f18224223,
    0xbfd5a8ca86909000,
    0x3ff6524f99a51ed9,
    0xbfd54f4356035000,
    0x3ff63356aa8f24c4,
    0xbfd4f637c36b4000,
    0x3ff614b36b9ddc14,
    0xbfd49da7fda85000,
    0x3ff5f66452c65c4c,
    0xbfd445923989a800,
    0x3ff5d867b5912c4f,
    0xbfd3edf439b0b800,
    0x3ff5babccb5b90de,
    0xbfd396ce448f7000,
    0x3ff59d61f2d91a78,
    0xbfd3401e17bda000,
    0x3ff5805612465687,
    0xbfd2e9e2ef468000,
    0x3ff56397cee76bd3,
    0xbfd2941b3830e000,
    0x3ff54725e2a77f93,
    0xbfd23ec58cda8800,
    0x3ff52aff42064583,
    0xbfd1e9e129279000,
    0x3ff50f22dbb2bddf,
    0xbfd1956d2b48f800,
    0x3ff4f38f4734ded7,
    0xbfd141679ab9f800,
    0x3ff4d843cfde2840,
    0xbfd0edd094ef9800,
    0x3ff4bd3ec078a3c8,
    0xbfd09aa518db1000,
    0x3ff4a27fc3e0258a,
    0xbfd047e65263b800,
    0x3ff4880524d48434,
    0xbfcfeb224586f000,
    0x3ff46dce1b192d0b,
    0xbfcf474a7517b000,
    0x3ff453d9d3391854,
    0xbfcea4443d103000,
    0x3ff43a2744b4845a,
    0xbfce020d44e9b000,
    0x3ff420b54115f8fb,
    0xbfcd60a22977f000,
    0x3ff40782da3ef4b1,
    0xbfccc00104959000,
    0x3ff3ee8f5d57fe8f,
    0xbfcc202956891000,
    0x3ff3d5d9a00b4ce9,
    0xbfcb81178d811000,
    0x3ff3bd60c010c12b,
    0xbfcae2c9ccd3d000,
    0x3ff3a5242b75dab8,
    0xbfca45402e129000,
    0x3ff38d22cd9fd002,
    0xbfc9a877681df000,
    0x3ff3755bc5847a1c,
    0xbfc90c6d69483000,
    0x3ff35dce49ad36e2,
    0xbfc87120a645c000,
    0x3ff34679984dd440,
    0xbfc7d68fb4143000,
    0x3ff32f5cceffcb24,
    0xbfc73cb83c627000,
    0x3ff3187775a10d49,
    0xbfc6a39a9b376000,
    0x3ff301c8373e3990,
    0xbfc60b3154b7a000,
    0x3ff2eb4ebb95f841,
    0xbfc5737d76243000,
    0x3ff2d50a0219a9d1,
    0xbfc4dc7b8fc23000,
    0x3ff2bef9a8b7fd2a,
    0xbfc4462c51d20000,
    0x3ff2a91c7a0c1bab,
    0xbfc3b08abc830000,
    0x3ff293726014b530,
    0xbfc31b996b490000,
    0x3ff27dfa5757a1f5,
    0xbfc2875490a44000,
    0x3ff268b39b1d3bbf,
    0xbfc1f3b9f879a000,
    0x3ff2539d838ff5bd,
    0xbfc160c8252ca000,
    0x3ff23eb7aac9083b,
    0xbfc0ce7f57f72000,
    0x3ff22a012ba940b6,
    0xbfc03cdc49fea000,
    0x3ff2157996cc4132,
    0xbfbf57bdbc4b8000,
    0x3ff201201dd2fc9b,
    0xbfbe370896404000,
    0x3ff1ecf4494d480b,
    0xbfbd17983ef94000,
    0x3ff1d8f5528f6569,
    0xbfbbf9674ed8a000,
    0x3ff1c52311577e7c,
    0xbfbadc79202f6000,
    0x3ff1b17c74cb26e9,
    0xbfb9c0c3e7288000,
    0x3ff19e010c2c1ab6,
    0xbfb8a646b372c000,
    0x3ff18ab07bb670bd,
    0xbfb78d01b3ac0000,
    0x3ff1778a25efbcb6,
    0xbfb674f145380000,
    0x3ff1648d354c31da,
    0xbfb55e0e6d878000,
    0x3ff151b990275fdd,
    0xbfb4485cdea1e000,
    0x3ff13f0ea432d24c,
    0xbfb333d94d6aa000,
    0x3ff12c8b7210f9da,
    0xbfb22079f8c56000,
    0x3ff11a3028ecb531,
    0xbfb10e4698622000,
    0x3ff107fbda8434af,
    0xbfaffa6c6ad20000,
    0x3ff0f5ee0f4e6bb3,
    0xbfadda8d4a774000,
    0x3ff0e4065d2a9fce,
    0xbfabbcece4850000,
    0x3ff0d244632ca521,
    0xbfa9a1894012c000,
    0x3ff0c0a77ce2981a,
    0xbfa788583302c000,
    0x3ff0af2f83c636d1,
    0xbfa5715e67d68000,
    0x3ff09ddb98a01339,
    0xbfa35c8a49658000,
    0x3ff08cabaf52e7df,
    0xbfa149e364154000,
    0x3ff07b9f2f4e28fb,
    0xbf9e72c082eb8000,
    0x3ff06ab58c358f19,
    0xbf9a55f152528000,
    0x3ff059eea5ecf92c,
    0xbf963d62cf818000,
    0x3ff04949cdd12c90,
    0xbf9228fb8caa0000,
    0x3ff038c6c6f0ada9,
    0xbf8c317b20f90000,
    0x3ff02865137932a9,
    0xbf8419355daa0000,
    0x3ff0182427ea7348,
    0xbf781203c2ec0000,
    0x3ff008040614b195,
    0xbf60040979240000,
    0x3fefe01ff726fa1a,
    0x3f6feff384900000,
    0x3fefa11cc261ea74,
    0x3f87dc41353d0000,
    0x3fef6310b081992e,
    0x3f93cea3c4c28000,
    0x3fef25f63ceeadcd,
    0x3f9b9fc114890000,
    0x3feee9c8039113e7,
    0x3fa1b0d8ce110000,
    0x3feeae8078cbb1ab,
    0x3fa58a5bd001c000,
    0x3fee741aa29d0c9b,
    0x3fa95c8340d88000,
    0x3fee3a91830a99b5,
    0x3fad276aef578000,
    0x3fee01e009609a56,
    0x3fb07598e598c000,
    0x3fedca01e577bb98,
    0x3fb253f5e30d2000,
    0x3fed92f20b7c9103,
    0x3fb42edd8b380000,
    0x3fed5cac66fb5cce,
    0x3fb606598757c000,
    0x3fed272caa5ede9d,
    0x3fb7da76356a0000,
    0x3fecf26e3e6b2ccd,
    0x3fb9ab434e1c6000,
    0x3fecbe6da2a77902,
    0x3fbb78c7bb0d6000,
    0x3fec8b266d37086d,
    0x3fbd431332e72000,
    0x3fec5894bd5d5804,
    0x3fbf0a3171de6000,
    0x3fec26b533bb9f8c,
    0x3fc067152b914000,
    0x3febf583eeece73f,
    0x3fc147858292b000,
    0x3febc4fd75db96c1,
    0x3fc2266ecdca3000,
    0x3feb951e0c864a28,
    0x3fc303d7a6c55000,
    0x3feb65e2c5ef3e2c,
    0x3fc3dfc33c331000,
    0x3feb374867c9888b,
    0x3fc4ba366b7a8000,
    0x3feb094b211d304a,
    0x3fc5933928d1f000,
    0x3feadbe885f2ef7e,
    0x3fc66acd2418f000,
    0x3feaaf1d31603da2,
    0x3fc740f8ec669000,
    0x3fea82e63fd358a7,
    0x3fc815c0f51af000,
    0x3fea5740ef09738b,
    0x3fc8e92954f68000,
    0x3fea2c2a90ab4b27,
    0x3fc9bb3602f84000,
    0x3fea01a01393f2d1,
    0x3fca8bed1c2c0000,
    0x3fe9d79f24db3c1b,
    0x3fcb5b515c01d000,
    0x3fe9ae2505c7b190,
    0x3fcc2967ccbcc000,
    0x3fe9852ef297ce2f,
    0x3fccf635d5486000,
    0x3fe95cbaeea44b75,
    0x3fcdc1bd3446c000,
    0x3fe934c69de74838,
    0x3fce8c01b8cfe000,
    0x3fe90d4f2f6752e6,
    0x3fcf5509c0179000,
    0x3fe8e6528effd79d,
    0x3fd00e6c121fb800,
    0x3fe8bfce9fcc007c,
    0x3fd071b80e93d000,
    0x3fe899c0dabec30e,
    0x3fd0d46b9e867000,
    0x3fe87427aa2317fb,
    0x3fd13687334bd000,
    0x3fe84f00acb39a08,
    0x3fd1980d67234800,
    0x3fe82a49e8653e55,
    0x3fd1f8ffe0cc8000,
    0x3fe8060195f40260,
    0x3fd2595fd7636800,
    0x3fe7e22563e0a329,
    0x3fd2b9300914a800,
    0x3fe7beb377dcb5ad,
    0x3fd3187210436000,
    0x3fe79baa679725c2,
    0x3fd377266dec1800,
    0x3fe77907f2170657,
    0x3fd3d54ffbaf3000,
    0x3fe756cadbd6130c,
    0x3fd432eee32fe000,
];

/// `e^x`, as glibc's `exp` computes it on a CPU with FMA.
#[inline]
pub fn exp(x: f64) -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("fma") {
            #[target_feature(enable = "fma")]
            fn fused(x: f64) -> f64 {
                exp_body(x)
            }
            // SAFETY: the CPU has FMA, checked just above.
            return unsafe { fused(x) };
        }
    }
    exp_body(x)
}

/// `ln x`, as glibc's `log` computes it on a CPU with FMA.
#[inline]
pub fn ln(x: f64) -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("fma") {
            #[target_feature(enable = "fma")]
            fn fused(x: f64) -> f64 {
                ln_body(x)
            }
            // SAFETY: the CPU has FMA, checked just above.
            return unsafe { fused(x) };
        }
    }
    ln_body(x)
}

#[inline(always)]
fn d(bits: u64) -> f64 {
    f64::from_bits(bits)
}

#[inline(always)]
fn exp_body(x: f64) -> f64 {
    let t = &EXP_DATA;
    let (invln2n, negln2hin, negln2lon) = (d(t[0]), d(t[1]), d(t[2]));
    let (c2, c3, c4, c5, shift) = (d(t[3]), d(t[4]), d(t[5]), d(t[6]), d(t[7]));
    let ix = x.to_bits();
    let mut abstop = (ix >> 52) & 0x7ff;
    if abstop.wrapping_sub(0x3c9) > 0x3e {
        if abstop < 0x3c9 {
            // |x| < 2^-54: 1 + x rounds right.
            return 1.0 + x;
        }
        if abstop >= 0x409 {
            if ix == f64::NEG_INFINITY.to_bits() {
                return 0.0;
            }
            if abstop == 0x7ff {
                return 1.0 + x;
            }
            // Underflow to 0 or overflow to infinity.
            return if ix >> 63 != 0 { 0.0 } else { f64::INFINITY };
        }
        // Large |x| with a result that may still be finite: scaled in `special`.
        abstop = 0;
    }
    // x = k ln2/N + r, |r| <= ln2/2N; exp(x) = 2^(k/N) exp(r).
    let kd = fma(x, invln2n, shift);
    let ki = kd.to_bits();
    let kd = kd - shift;
    let r = fma(kd, negln2hin, x);
    let r = fma(kd, negln2lon, r);
    let idx = 2 * (ki & 0x7f) as usize;
    let top = ki << 45;
    let tail = d(t[14 + idx]);
    let sbits = t[15 + idx].wrapping_add(top);
    let r2 = r * r;
    let p23 = fma(r, c3, c2);
    let p45 = fma(r, c5, c4);
    let tmp = fma(p23, r2, tail + r);
    let tmp = fma(r2 * r2, p45, tmp);
    if abstop == 0 {
        return special(tmp, sbits, ki);
    }
    let scale = d(sbits);
    fma(scale, tmp, scale)
}

/// `exp` where `2^(k/N)` over- or underflows: the result scaled into range and back.
#[inline(always)]
fn special(tmp: f64, sbits: u64, ki: u64) -> f64 {
    if ki & 0x8000_0000 == 0 {
        // k > 0: the exponent of scale might have overflowed by <= 460.
        let scale = d(sbits.wrapping_sub(1009 << 52));
        return d(0x7f00_0000_0000_0000) * fma(scale, tmp, scale);
    }
    // k < 0: care in the subnormal range (one rounding of the result).
    let scale = d(sbits.wrapping_add(1022 << 52));
    let p = tmp * scale;
    let mut y = scale + p;
    if y < 1.0 {
        let lo = scale - y + p;
        let hi = 1.0 + y;
        let lo = 1.0 - hi + y + lo;
        y = (lo + hi) - 1.0;
        if y == 0.0 {
            return 0.0;
        }
    }
    d(0x0010_0000_0000_0000) * y
}

/// glibc's `__math_invalid`: NaN from `(x - x) / (x - x)` (a NaN input keeps its payload).
#[allow(clippy::eq_op)]
fn invalid(x: f64) -> f64 {
    (x - x) / (x - x)
}

#[inline(always)]
fn ln_body(x: f64) -> f64 {
    let t = &LOG_DATA;
    let (ln2hi, ln2lo) = (d(t[0]), d(t[1]));
    let a = |i: usize| d(t[2 + i]);
    let b = |i: usize| d(t[7 + i]);
    let mut ix = x.to_bits();
    const LO: u64 = 0x3fee_0000_0000_0000; // 1 - 2^-4
    const HI: u64 = 0x3ff1_0900_0000_0000; // 1 + 0x1.09p-4
    if ix.wrapping_sub(LO) < HI - LO {
        // Close to 1.
        if ix == 1f64.to_bits() {
            return 0.0;
        }
        let r = x - 1.0;
        let r2 = r * r;
        let r3 = r * r2;
        let p12 = fma(r, b(2), b(1));
        let p45 = fma(r, b(5), b(4));
        let p78 = fma(r, b(8), b(7));
        let p123 = fma(r2, b(3), p12);
        let p456 = fma(r2, b(6), p45);
        let p789 = fma(r2, b(9), p78);
        let q = fma(r3, b(10), p789);
        let q = fma(q, r3, p456);
        let q = fma(q, r3, p123);
        // Products by 2^27 and by -0.5 are exact: fused or not, the same values.
        let rhi = fma(-(2f64.powi(27)), r, fma(r, 2f64.powi(27), r));
        let rlo = r - rhi;
        let rhi2 = rhi * rhi;
        let hi = fma(rhi2, b(0), r);
        let lo = fma(rhi2, b(0), r - hi);
        let lo = fma(b(0) * rlo, r + rhi, lo);
        let y = fma(q, r3, lo);
        return hi + y;
    }
    let top = ix >> 48;
    if top.wrapping_sub(0x0010) > 0x7ff0 - 0x0010 - 1 {
        if ix << 1 == 0 {
            return f64::NEG_INFINITY;
        }
        if ix == f64::INFINITY.to_bits() {
            return x;
        }
        if top & 0x8000 != 0 || top & 0x7ff0 == 0x7ff0 {
            return invalid(x);
        }
        // Subnormal: normalize.
        ix = (x * d(0x4330_0000_0000_0000))
            .to_bits()
            .wrapping_sub(52 << 52);
    }
    const OFF: u64 = 0x3fe6_0000_0000_0000;
    let tmp = ix.wrapping_sub(OFF);
    let i = ((tmp >> 45) & 0x7f) as usize;
    let k = (tmp as i64) >> 52;
    let iz = ix.wrapping_sub(tmp & (0xfff << 52));
    let (invc, logc) = (d(t[18 + 2 * i]), d(t[19 + 2 * i]));
    let z = d(iz);
    let kd = k as f64;
    let w = fma(kd, ln2hi, logc);
    let r = fma(z, invc, -1.0);
    let p12 = fma(r, a(2), a(1));
    let hi = r + w;
    let r2 = r * r;
    let lo = fma(kd, ln2lo, w - hi + r);
    let r3 = r * r2;
    let p34 = fma(r, a(4), a(3));
    let lo = fma(r2, a(0), lo);
    let p = fma(p34, r2, p12);
    fma(r3, p, lo) + hi
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Inputs over the ranges that matter: Gaussian weights and likelihoods (exp of negative
    /// numbers down to underflow), entropies and log-likelihoods (ln of (0, 1] and beyond),
    /// and the edges: near 1, subnormals, zero, infinities, NaN.
    fn inputs() -> Vec<f64> {
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let mut v = vec![
            0.0,
            -0.0,
            1.0,
            -1.0,
            0.5,
            2.0,
            1e-300,
            5e-324,
            1e-310,
            709.7,
            709.8,
            -708.3,
            -745.0,
            -745.2,
            -744.5,
            -1000.0,
            1000.0,
            1e-17,
            -1e-17,
            0.9375,
            1.0625,
            0.999999,
            1.000001,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::MAX,
            f64::MIN_POSITIVE,
        ];
        for _ in 0..200_000 {
            let u = (next() >> 11) as f64 / (1u64 << 53) as f64;
            v.push(-60.0 * u);
            v.push(-800.0 * u);
            v.push(u);
            v.push(1.0 + (u - 0.5) * 0.15);
            v.push(f64::from_bits(next() >> 2));
        }
        v
    }

    fn same(a: f64, b: f64) -> bool {
        a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
    }

    #[test]
    fn known_values() {
        assert_eq!(exp(0.0), 1.0);
        assert_eq!(exp(1.0), std::f64::consts::E);
        assert_eq!(ln(1.0), 0.0);
        assert_eq!(ln(std::f64::consts::E), 1.0);
        assert_eq!(ln(2.0), std::f64::consts::LN_2);
        assert_eq!(exp(-1000.0), 0.0);
        assert_eq!(exp(1000.0), f64::INFINITY);
        assert_eq!(ln(0.0), f64::NEG_INFINITY);
        assert!(ln(-1.0).is_nan() && exp(f64::NAN).is_nan());
        assert!(exp(-745.0) > 0.0 && exp(-745.0) < 1e-320);
        // Bits of glibc 2.36 on an FMA CPU where its build without FMA gives the next or the
        // previous double.
        assert_eq!(exp(-3.3618254290799032).to_bits(), 0x3fa1_c084_3f56_70eb);
        assert_eq!(exp(-1.53563126635329).to_bits(), 0x3fcb_8f98_c2ba_8aef);
        assert_eq!(ln(0.47031056539767335).to_bits(), 0xbfe8_23bb_d45e_5deb);
        assert_eq!(ln(0.3443440629532819).to_bits(), 0xbff1_0ecd_7d37_9152);
    }

    /// Where the C library is glibc on a CPU with FMA (the machines the bits are defined by),
    /// every input gives the C library's bits.
    #[test]
    fn equal_to_glibc_with_fma() {
        if !(cfg!(all(
            target_os = "linux",
            target_env = "gnu",
            target_arch = "x86_64"
        )) && fma_cpu())
        {
            eprintln!("not glibc on an FMA CPU: compared with the known values only");
            return;
        }
        let mut bad = Vec::new();
        for x in inputs() {
            if !same(exp(x), x.exp()) {
                bad.push(("exp", x));
            }
            if !same(ln(x), x.ln()) {
                bad.push(("ln", x));
            }
        }
        assert!(
            bad.is_empty(),
            "{} differ, first {:?}",
            bad.len(),
            &bad[..bad.len().min(5)]
        );
    }

    fn fma_cpu() -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            std::arch::is_x86_feature_detected!("fma")
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            false
        }
    }

    /// A digest of many results, the same on every CPU (the cross-CPU test runs this under
    /// qemu without FMA and compares).
    pub(crate) fn digest() -> u64 {
        inputs().into_iter().fold(0u64, |h, x| {
            let h = h.rotate_left(7) ^ exp(x).to_bits();
            h.wrapping_mul(0x100_0000_01b3) ^ ln(x).to_bits()
        })
    }

    #[test]
    fn digest_is_printed_for_the_cross_cpu_test() {
        println!("math digest {:016x}", digest());
    }

    /// This test binary under qemu's emulation of a CPU without FMA (Nehalem: glibc's
    /// software `fma`) and of one with FMA but no AVX-512 (Haswell) gives the same digest.
    /// Needs `qemu-x86_64` (Debian's qemu-user, which `scripts/test` installs).
    #[test]
    #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
    fn the_same_bits_on_emulated_cpus() {
        let exe = std::env::current_exe().expect("the test binary");
        let want = format!("math digest {:016x}", digest());
        for cpu in ["Nehalem", "Haswell"] {
            let out = std::process::Command::new("qemu-x86_64")
                .args(["-cpu", cpu])
                .arg(&exe)
                .args([
                    "math::tests::digest_is_printed_for_the_cross_cpu_test",
                    "--exact",
                    "--nocapture",
                ])
                .output()
                .expect("run qemu-x86_64 (Debian's qemu-user)");
            let text = String::from_utf8_lossy(&out.stdout);
            let got = text.lines().find(|l| l.starts_with("math digest"));
            assert_eq!(got, Some(want.as_str()), "under -cpu {cpu}: {text}");
        }
    }
}
