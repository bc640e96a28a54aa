//! PDO mapping, frames and the configuration sequence.

use super::*;

fn od() -> ObjectDictionary {
    crate::od::epos2()
}

const STATUS: ObjectIndex = ObjectIndex::new(0x6041, 0);
const POSITION: ObjectIndex = ObjectIndex::new(0x6064, 0);
const ANALOG1: ObjectIndex = ObjectIndex::new(0x207C, 1);

#[test]
fn feedback_mapping_encodes_and_decodes() {
    let map = PdoMap::from_od(&od(), &[STATUS, POSITION, ANALOG1]).unwrap();
    assert_eq!(map.bits(), 64);
    let vals = [Value::Unsigned(0x0637), Value::Signed(-4096), Value::Signed(2750)];
    let data = map.encode(&vals).unwrap();
    assert_eq!(data, [0x37, 0x06, 0x00, 0xF0, 0xFF, 0xFF, 0xBE, 0x0A]);
    let back = map.decode(&data).unwrap();
    assert_eq!(back, vec![(STATUS, vals[0].clone()), (POSITION, vals[1].clone()), (ANALOG1, vals[2].clone())]);
    assert!(matches!(map.decode(&data[..7]), Err(PdoError::Length { got: 7, want: 8 })));
    assert!(matches!(map.encode(&vals[..2]), Err(PdoError::Count { .. })));
    assert!(map.encode(&[Value::Unsigned(70000), vals[1].clone(), vals[2].clone()]).is_err());
}

#[test]
fn mapping_checks() {
    let od = od();
    assert!(matches!(PdoMap::from_od(&od, &[ObjectIndex::new(0x6402, 0)]), Err(PdoError::NotMappable(..))));
    assert!(matches!(PdoMap::from_od(&od, &[ObjectIndex::new(0x5000, 0)]), Err(PdoError::NoObject(_))));
    let too_long = [POSITION, POSITION, STATUS];
    assert!(matches!(PdoMap::from_od(&od, &too_long), Err(PdoError::TooLong(80))));
    let m = PdoMap::from_values(&od, &[0x6041_0010, 0x6064_0020]).unwrap();
    assert_eq!(m.entries.len(), 2);
    assert!(PdoMap::from_values(&od, &[0x6041_0008]).is_err(), "length must match the type");
}

#[test]
fn configuration_follows_the_cia_301_procedure() {
    let node = NodeId::new(2).unwrap();
    let cfg = PdoConfig {
        direction: Direction::Tpdo,
        number: 1,
        cob_id: PdoConfig::default_cob_id(Direction::Tpdo, 1, node),
        transmission: Transmission::every_sync(1).expect("1 is in 1..=240"),
        inhibit_100us: None,
        map: PdoMap::from_od(&od(), &[STATUS, POSITION, ANALOG1]).unwrap(),
    };
    let w: Vec<(String, Value)> = cfg.writes().unwrap().into_iter().map(|(o, v, _)| (o.to_string(), v)).collect();
    let expect = [
        ("0x1800:01", 0xC000_0182u64),
        ("0x1800:02", 1),
        ("0x1A00:00", 0),
        ("0x1A00:01", 0x6041_0010),
        ("0x1A00:02", 0x6064_0020),
        ("0x1A00:03", 0x207C_0110),
        ("0x1A00:00", 3),
        ("0x1800:01", 0x4000_0182),
    ];
    let expect: Vec<(String, Value)> = expect.iter().map(|(o, v)| (o.to_string(), Value::Unsigned(*v))).collect();
    assert_eq!(w, expect);
    let rpdo = PdoConfig { direction: Direction::Rpdo, number: 5, ..cfg.clone() };
    assert!(matches!(rpdo.writes(), Err(PdoError::Number(5))));
    let f = cfg.frame(&[Value::Unsigned(1), Value::Signed(2), Value::Signed(3)]).unwrap();
    assert_eq!(f.raw_id(), 0x182);
    // An RPDO's COB-ID is the identifier alone; a TPDO's keeps maxon's bit 30 (no RTR).
    let rpdo1 = PdoConfig { direction: Direction::Rpdo, cob_id: CobId::new(0x202).unwrap(), ..cfg };
    assert_eq!(rpdo1.cob_id_value(), 0x202);
    assert!(same_cob_id(0x4000_0182, 0x182) && same_cob_id(0x182, 0x4000_0182), "bit 30 is the drive's");
    assert!(!same_cob_id(0x8000_0182, 0x182), "the valid bit counts");
    assert!(!same_cob_id(0x183, 0x182), "the identifier counts");
}
